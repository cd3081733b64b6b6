"""Outputs under faults: every file written atomically, a run.json manifest that tells a
complete run from a partial one, one run per --out folder, and --out checked before the work.

Faults are injected where they would strike: `os.replace` (the moment a finished file is
moved into place) raises KeyboardInterrupt or a full disk's OSError, a CSV writer is
interrupted midway, and --out lies under a regular file. The library's computations are
replaced by stubs that fail the test if they are called, so these tests run in moments.
"""

import csv
import errno
import fnmatch
import hashlib
import json
import os
import types

import numpy as np
import pytest
from click.testing import CliRunner

import feh_jax as fj
from feh_jax import _run_folder, plots
from feh_jax._jsonio import atomic_path, write_csv, write_json
from feh_jax._run_folder import WRITES, RunFolder
from feh_jax._sweep import SweepResult
from feh_jax.cli import main


def _invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _fail_at(monkeypatch, name, exc):
    """Make `os.replace` raise `exc` when it would put the file `name` in place."""
    real = os.replace

    def replace(src, dst, *a, **kw):
        if os.path.basename(os.fspath(dst)) == name:
            raise exc
        return real(src, dst, *a, **kw)

    monkeypatch.setattr(os, "replace", replace)


def _manifest(folder):
    return json.loads((folder / "run.json").read_text())


def _no_temporary_files(folder):
    return not [n for n in os.listdir(folder) if n.startswith(".")]


def _sweep_result():
    a = np.array([1.0, np.nan])
    return SweepResult(
        axes={"U": np.array([0.6, 0.63])},
        **dict.fromkeys(("amplitude_m", "frequency_Hz", "P_f_to_VI_W", "P_f_to_b_W"), a),
        max_abs_alpha_r_deg=a,
        status=["cycle", "rest"],
        growth_rate=a,
        grid_shape=(2,),
    )


def _figure(path):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(1, 1))
    fig.subplots().plot([0, 1])
    return plots._save(fig, path)


_WRITERS = {
    "json": ("x.json", lambda p: write_json(p, {"new": 1})),
    "csv": ("x.csv", lambda p: write_csv(p, ["a"], [["2"]])),
    "force_table": ("t.csv", lambda p: fj.parkinson_smith_table().to_csv(p)),
    "npz": ("s.npz", lambda p: _sweep_result().save_npz(p)),
    "sweep_json": ("s.json", lambda p: _sweep_result().save_json(p)),
    "figure": ("f.png", _figure),
}


@pytest.mark.parametrize("kind", sorted(_WRITERS))
def test_interrupted_write_keeps_the_previous_file(tmp_path, monkeypatch, kind):
    """A kill (KeyboardInterrupt) at the moment a file goes into place: the previous
    complete file stands, byte for byte, and no temporary file is left; unhindered, the
    writer puts its whole file there."""
    name, write = _WRITERS[kind]
    target = tmp_path / name
    target.write_bytes(b"previous complete file\n")
    with monkeypatch.context() as m:
        _fail_at(m, name, KeyboardInterrupt())
        with pytest.raises(KeyboardInterrupt):
            write(target)
    assert target.read_bytes() == b"previous complete file\n"
    assert os.listdir(tmp_path) == [name]
    write(target)
    assert target.read_bytes() != b"previous complete file\n" and _no_temporary_files(tmp_path)


def test_writers_formats(tmp_path):
    """The atomic writers' files read back as before: a PNG named by its extension (and,
    without one, matplotlib's default appended, as `savefig` does), an npz, strict JSON."""
    _figure(tmp_path / "f.png")
    assert (tmp_path / "f.png").read_bytes()[:4] == b"\x89PNG"
    _figure(tmp_path / "g")
    assert (tmp_path / "g.png").read_bytes()[:4] == b"\x89PNG"
    _sweep_result().save_npz(tmp_path / "s.npz")
    z = np.load(tmp_path / "s.npz")
    assert list(z["status"]) == ["cycle", "rest"] and np.isnan(z["amplitude_m"][1])
    _sweep_result().save_json(tmp_path / "s.json")
    assert json.loads((tmp_path / "s.json").read_text())["amplitude_m"] == [1.0, None]


def test_atomic_path_names_the_target_in_its_error(tmp_path, monkeypatch):
    _fail_at(monkeypatch, "x.json", OSError(errno.ENOSPC, "No space left on device"))
    with pytest.raises(OSError, match="No space left") as e:
        with atomic_path(tmp_path / "x.json") as tmp, open(tmp, "w") as fh:
            fh.write("{}")
    assert e.value.filename == str(tmp_path / "x.json") and os.listdir(tmp_path) == []


def test_manifest_of_a_complete_run(tmp_path):
    out = tmp_path / "d"
    r = _invoke("defaults", "--out", out)
    assert r.exit_code == 0, r.output
    m = _manifest(out)
    assert m["finished"] is True and m["command"] == "defaults"
    assert m["feh_jax_version"] and m["options"]["out"] == str(out) and m["inputs"] == {}
    assert [f["name"] for f in m["files"]] == ["force_table.csv", "params.json"]
    for f in m["files"]:
        data = (out / f["name"]).read_bytes()
        assert f["bytes"] == len(data) and f["sha256"] == hashlib.sha256(data).hexdigest()
        assert any(fnmatch.fnmatchcase(f["name"], p) for p in WRITES["defaults"])


def test_killed_run_is_marked_partial(tmp_path, monkeypatch):
    """Killed at its second file: run.json says finished false, the first file is whole,
    the second absent (never half-written), no temporary file."""
    out = tmp_path / "d"
    _fail_at(monkeypatch, "force_table.csv", KeyboardInterrupt())
    r = _invoke("defaults", "--out", out)
    assert r.exit_code != 0
    assert _manifest(out)["finished"] is False
    assert json.loads((out / "params.json").read_text())["beam"]
    assert not (out / "force_table.csv").exists() and _no_temporary_files(out)
    # A partial run is another run's folder too, named as partial.
    monkeypatch.undo()
    r = _invoke("defaults", "--out", out)
    assert r.exit_code == 1 and "partial run" in r.output and "--overwrite" in r.output
    r = _invoke("defaults", "--out", out, "--overwrite")
    assert r.exit_code == 0 and _manifest(out)["finished"] is True


def test_full_disk_during_the_writes(tmp_path, monkeypatch):
    """A disk that fills while the outputs are written: one error line naming the file, no
    traceback, and a manifest that says the run did not finish."""
    out = tmp_path / "d"
    _fail_at(monkeypatch, "params.json", OSError(errno.ENOSPC, "No space left on device"))
    r = _invoke("defaults", "--out", out)
    assert r.exit_code == 1 and isinstance(r.exception, SystemExit)
    line = r.output.strip()
    assert "\n" not in line and "No space left on device" in line and "params.json" in line
    assert _manifest(out)["finished"] is False and not (out / "params.json").exists()


def test_one_run_per_folder(tmp_path):
    """Another run's folder is refused, naming the folder and --overwrite, and left as it
    was; --overwrite removes the files the earlier manifest lists (a stale fitted table or
    figure does not stay beside the new files) and keeps what is not a run's."""
    out = tmp_path / "d"
    assert _invoke("defaults", "--out", out).exit_code == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    r = _invoke("defaults", "--out", out)
    assert r.exit_code == 1 and str(out) in r.output and "--overwrite" in r.output
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    # An earlier calibration's files, as its manifest lists them, and a file of the user's.
    stale = ["calibration.json", "fig5_record03.png", "loss_history.png"]
    for n in stale + ["notes.txt"]:
        (out / n).write_text("old")
    (tmp_path / "outside.txt").write_text("keep")
    files = [{"name": n} for n in stale + ["../outside.txt"]]
    write_json(out / "run.json", {"command": "calibrate", "writes": ["*"], "files": files})
    r = _invoke("defaults", "--out", out, "--overwrite")
    assert r.exit_code == 0, r.output
    names = sorted(os.listdir(out))
    assert names == ["force_table.csv", "notes.txt", "params.json", "run.json"]
    assert (tmp_path / "outside.txt").read_text() == "keep"  # never outside the folder


def test_a_folder_of_an_older_run_without_manifest_is_refused(tmp_path, no_work):
    (tmp_path / "sweep.json").write_text("{}")
    r = _invoke("sweep", "--U", "0.6,0.62", "--out", tmp_path)
    assert r.exit_code == 1 and "sweep.json" in r.output and "--overwrite" in r.output


def test_overwrite_keeps_the_runs_own_inputs(tmp_path):
    """An input that lies in --out (the params of the run before) is not removed before it
    is read."""
    assert _invoke("defaults", "--out", tmp_path).exit_code == 0
    inputs = _run_folder.input_files(params=tmp_path / "params.json")
    run = RunFolder.open(tmp_path, "sweep", inputs=inputs, overwrite=True)
    assert run.replacing == ("force_table.csv",)
    assert run.record["inputs"]["params"]["sha256"]


def _must_not_run(*a, **kw):
    pytest.fail("the computation started before --out was checked")


@pytest.fixture
def no_work(monkeypatch):
    """Every command's computation replaced by a failure of the test."""
    import feh_jax._calibrate
    import feh_jax._design
    import feh_jax._diagnose
    import feh_jax._harvester_continuation
    import feh_jax._reproduce
    import feh_jax._simulate
    import feh_jax._sweep

    for mod, name in [
        (feh_jax._simulate, "simulate"),
        (feh_jax._sweep, "sweep"),
        (feh_jax._calibrate, "calibrate"),
        (feh_jax._diagnose, "diagnose"),
        (feh_jax._harvester_continuation, "harvester_continuation"),
        (feh_jax._design, "design_start"),
        (feh_jax._reproduce, "reproduce"),
    ]:
        monkeypatch.setattr(mod, name, _must_not_run)


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    t, w = fj.reconstructed_record()
    camp = fj.Campaign("c", (fj.Record(t=t, w=w, U=0.63, name="fig4"),))
    return fj.save_campaign(camp, tmp_path_factory.mktemp("camp"))


_COMMANDS = {
    "simulate": ["simulate", "--t1", "1"],
    "sweep": ["sweep", "--U", "0.6,0.62"],
    "calibrate": ["calibrate", "CAMPAIGN"],
    "diagnose": ["diagnose", "CAMPAIGN"],
    "continue": ["continue", "--U", "0.5:0.6"],
    "optimize": ["optimize"],
    "reproduce": ["reproduce"],
    "defaults": ["defaults"],
}


@pytest.mark.parametrize("command", sorted(_COMMANDS))
def test_unwritable_out_fails_before_the_work(tmp_path, no_work, campaign, command):
    """--out under a regular file (root writes through chmod, so a read-only folder is no
    test here): one line naming --out, exit status 1, before any computation."""
    (tmp_path / "file.txt").write_text("a file, not a folder")
    out = tmp_path / "file.txt" / ("x.csv" if command == "simulate" else "out")
    args = [campaign if a == "CAMPAIGN" else a for a in _COMMANDS[command]]
    r = _invoke(*args, "--out", out)
    assert r.exit_code == 1 and isinstance(r.exception, SystemExit), r.output
    last = r.output.strip().splitlines()[-1]
    assert last.startswith("Error: --out") and str(out) in last and "Traceback" not in r.output


def test_read_only_folder_and_missing_folder(tmp_path, monkeypatch, no_work):
    """A folder where nothing can be created (the probe file refused, as on a read-only
    or full disk), and simulate's CSV in a folder that does not exist."""
    real_open = open

    def refusing_open(path, mode="r", *a, **kw):
        if "x" in mode:
            raise PermissionError(errno.EACCES, "Permission denied", path)
        return real_open(path, mode, *a, **kw)

    monkeypatch.setattr(_run_folder, "open", refusing_open, raising=False)
    r = _invoke("sweep", "--out", tmp_path / "o")
    assert r.exit_code == 1 and "cannot write in" in r.output and "Permission denied" in r.output
    r = _invoke("simulate", "--out", tmp_path / "missing" / "s.csv")
    assert r.exit_code == 1 and "does not exist" in r.output
    assert not (tmp_path / "missing").exists()


def test_failed_overwrite_run_keeps_the_previous_run(tmp_path, monkeypatch, campaign):
    """--overwrite removes the earlier files only when the new ones are ready: a run that
    fails in its computation leaves the earlier run whole."""
    import feh_jax._calibrate

    out = tmp_path / "d"
    assert _invoke("defaults", "--out", out).exit_code == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def failing(*a, **kw):
        raise ValueError("cannot calibrate here")

    monkeypatch.setattr(feh_jax._calibrate, "calibrate", failing)
    r = _invoke("calibrate", campaign, "--out", out, "--overwrite")
    assert r.exit_code == 1 and "cannot calibrate here" in r.output
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def _fake_trajectory(n=2001, fs=100.0):
    t = np.arange(n) / fs
    cols = ["w", "dw", "rotation", "alpha_r", "U_r", "F_l", "F_t", "P_f_to_VI"]
    return types.SimpleNamespace(t=t, out={c: np.sin(t) for c in cols})


def test_simulate_csv_interrupted_midway(tmp_path, monkeypatch):
    """Ctrl-C after 272 of 2,001 rows: the previous CSV stands whole (no 272-row record
    that reads as a valid 2.7-s run), a new path stays absent, and the run's manifest
    (`<csv>.run.json`) says finished false."""
    import feh_jax._simulate

    monkeypatch.setattr(feh_jax._simulate, "simulate", lambda *a, **kw: _fake_trajectory())
    real_writer = csv.writer

    def interrupted_writer(fh, *a, **kw):
        w = real_writer(fh, *a, **kw)

        def rows(rs):
            for k, row in enumerate(rs):
                if k == 272:
                    raise KeyboardInterrupt
                w.writerow(row)

        return types.SimpleNamespace(writerow=w.writerow, writerows=rows)

    old = tmp_path / "old.csv"
    old.write_text("t,w\n0,0.001\n")
    monkeypatch.setattr(csv, "writer", interrupted_writer)
    for path in (old, tmp_path / "new.csv"):
        r = _invoke("simulate", "--out", path)
        assert r.exit_code != 0
        assert json.loads(open(f"{path}.run.json").read())["finished"] is False
    assert old.read_text() == "t,w\n0,0.001\n" and not (tmp_path / "new.csv").exists()
    assert _no_temporary_files(tmp_path)
