"""Careless inputs are refused before any work, with a message that names the field (or the
file), the value and the expected range: never a traceback, a hang or rows of NaN."""

import copy
import importlib
import json

import numpy as np
import pytest
from click.testing import CliRunner

import feh_jax as fj
from feh_jax.cli import main

GOOD = fj.model_to_dict(fj.default_model())


def _params(tmp_path, mutate=None, name="p.json"):
    d = copy.deepcopy(GOOD)
    if mutate:
        mutate(d)
    p = tmp_path / name
    p.write_text(json.dumps(d))
    return p


@pytest.mark.parametrize(
    "mutate,match",
    [
        (lambda d: d["beam"].update(E=1e300), r"beam.E = 1e\+300 Pa lies outside its physical"),
        (lambda d: d["beam"].update(L=1e-30), r"beam.L = 1e-30 m lies outside .*\[1e-05, 100\] m"),
        (lambda d: d["vi"].update(m=5e3), r"vi.m = 5000 kg lies outside .*\[0, 1000\] kg"),
        (lambda d: d["fluid"].update(rho_f=1e9), r"fluid.rho_f = 1e\+09 kg/m\^3 lies outside"),
        (lambda d: d.update(n_modes=40), r"n_modes must be an integer from 1 to 10 .*got 40"),
        (lambda d: d["effects"].update(lift_offset={"F_0": 1e300}), r"effects.lift_offset.F_0 = "),
    ],
)
def test_params_outside_the_physical_ranges(tmp_path, mutate, match):
    with pytest.raises(ValueError, match=match):
        fj.load_params(_params(tmp_path, mutate))


def test_the_ranges_live_on_the_classes():
    # One declaration per parameter (its Coefficient), read by every loader.
    assert fj.Beam.meta["E"].limits == (1e3, 1e13)
    assert fj.ForceTable.meta["F_D"].limits == (0.0, 1e6)
    assert fj.Record.meta["U"].unit == "m/s"
    m = fj.model_from_dict(GOOD)  # the paper's values are well inside
    assert fj.model_to_dict(fj.model_from_dict(fj.model_to_dict(m))) == fj.model_to_dict(m)


def test_params_nested_deeply_or_not_utf8(tmp_path):
    deep = tmp_path / "deep.json"
    deep.write_text('{"beam": ' + "[" * 100_000 + "]" * 100_000 + "}")
    with pytest.raises(ValueError, match=r"deep.json: JSON nested too deeply"):
        fj.load_params(deep)
    latin = tmp_path / "latin.json"
    latin.write_bytes(json.dumps({**GOOD, "notes": "débit"}, ensure_ascii=False).encode("latin-1"))
    with pytest.raises(ValueError, match=r"latin.json: not UTF-8 text \(byte 0xe9"):
        fj.load_params(latin)
    r = CliRunner().invoke(
        main, ["simulate", "--params", str(latin), "--out", str(tmp_path / "x.csv")]
    )
    assert r.exit_code == 1 and "latin.json: not UTF-8" in r.output and "Traceback" not in r.output


def test_force_table_with_an_absurd_force(tmp_path, table):
    p = tmp_path / "t.csv"
    table.to_csv(p)
    lines = p.read_text().splitlines()
    cells = lines[3].split(",")
    cells[2] = "1e300"
    lines[3] = ",".join(cells)
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(
        ValueError, match=r"t.csv: force table: F_D = 1e\+300 N lies outside .* \(at U="
    ):
        fj.ForceTable.from_csv(p)


def _campaign(tmp_path, file):
    p = tmp_path / "campaign.json"
    p.write_text(json.dumps({"name": "c", "records": [{"file": file, "U": 0.63}]}))
    return p


@pytest.mark.parametrize(
    "file,match",
    [
        (5, r"records\[0\]: 'file' must be the name of a t,w CSV, got 5"),
        (None, r"'file' must be the name of a t,w CSV, got None"),
        ("", r"'file' must be the name"),
        (".", r"'file' '.' is a folder, not a t,w CSV"),
    ],
)
def test_campaign_file_entries(tmp_path, file, match):
    with pytest.raises(ValueError, match=match):
        fj.load_campaign(_campaign(tmp_path, file))


def test_campaign_speed_and_record_encoding(tmp_path):
    p = tmp_path / "campaign.json"
    p.write_text(json.dumps({"records": [{"file": "r.csv", "U": 630.0e3}]}))
    with pytest.raises(ValueError, match=r"records\[0\] \(r.csv\): U = 630000 m/s lies outside"):
        fj.load_campaign(p)
    (tmp_path / "r.csv").write_bytes(b"t,w\n0,\xff\n")
    p.write_text(json.dumps({"records": [{"file": "r.csv", "U": 0.63}]}))
    with pytest.raises(ValueError, match=r"r.csv: not UTF-8 text"):
        fj.load_campaign(p)


@pytest.mark.parametrize(
    "kw,match",
    [
        ({"t1": np.inf}, r"t1 must be finite and > 0 \(s\), got inf"),
        ({"t1": np.nan}, r"t1 must be finite and > 0 \(s\), got nan"),
        ({"fs": np.inf}, r"fs must be finite and > 0 \(Hz\), got inf"),
        ({"w0": np.nan}, r"w0 must be finite, got nan"),
        ({"U": np.inf}, r"flow speed U must be finite, got inf"),
        ({"U": 1e6}, r"U = 1e\+06 m/s is far outside the force table's 0.567-0.693 m/s"),
        ({"adaptive": False, "dt": -1e-3}, r"dt \(the fixed step\) must be finite and > 0"),
        ({"adaptive": False, "dt": np.nan}, r"dt \(the fixed step\) must be finite and > 0"),
        ({"adaptive": False, "dt": 0.0}, r"dt \(the fixed step\) must be finite and > 0"),
    ],
)
def test_simulate_refuses_before_any_work(model, table, kw, match):
    args = {"U": 0.63, "t1": 0.2, "fs": 50.0} | kw
    with pytest.raises(ValueError, match=match):
        fj.simulate(model, args.pop("U"), table, **args)


@pytest.mark.parametrize(
    "args,match",
    [
        (["--t1", "inf"], "t1 must be finite and > 0 (s), got inf"),
        (["--t1", "nan"], "t1 must be finite and > 0 (s), got nan"),
        (["--fs", "inf"], "fs must be finite and > 0 (Hz), got inf"),
        (["--U", "inf"], "flow speed U must be finite, got inf"),
        (["--U", "1e6"], "is far outside the force table's 0.567-0.693 m/s"),
        (["--w0", "nan"], "w0 must be finite, got nan"),
        (["--fixed-step", "-0.001"], "dt (the fixed step) must be finite and > 0 (s), got -0.001"),
        (["--fixed-step", "nan"], "dt (the fixed step) must be finite and > 0 (s), got nan"),
        (["--fixed-step", "0"], "dt (the fixed step) must be finite and > 0 (s), got 0.0"),
    ],
)
def test_simulate_command_refuses_before_any_work(tmp_path, args, match):
    out = tmp_path / "s.csv"
    r = CliRunner().invoke(main, ["simulate", "--t1", "0.2", *args, "--out", str(out)])
    assert r.exit_code == 1 and match in r.output, r.output
    assert r.exception is None or isinstance(r.exception, SystemExit)
    assert not out.exists()


def test_simulate_command_reports_the_solvers_message(tmp_path, monkeypatch):
    # A solver failure reaches the user as the library's own sentence, not a traceback.
    def fails(*a, **k):
        raise RuntimeError("simulate: the solver reached max_steps before t1 (raise max_steps)")

    monkeypatch.setattr(fj._simulate, "simulate", fails)
    r = CliRunner().invoke(main, ["simulate", "--t1", "0.2", "--out", str(tmp_path / "s.csv")])
    assert r.exit_code == 1 and "reached max_steps before t1" in r.output
    assert isinstance(r.exception, SystemExit)


def test_a_fixed_step_is_used_as_given(tmp_path):
    # --fixed-step 0.004 runs at 0.004 s (0 is refused above, no longer replaced by 0.002).
    out = tmp_path / "s.csv"
    args = ["simulate", "--t1", "0.2", "--fs", "50", "--fixed-step", "0.004", "--out", str(out)]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    ref = fj.simulate(fj.default_model(), 0.63, t1=0.2, fs=50.0, adaptive=False, dt=0.004)
    w = np.loadtxt(out, delimiter=",", skiprows=1, usecols=1)
    np.testing.assert_allclose(w, np.asarray(ref.w), rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize(
    "module, name, args",
    [
        ("_sweep", "sweep", ["sweep", "--U", "0.6:0.65:2", "--no-figures"]),
        ("_harvester_continuation", "harvester_continuation", ["continue", "--U", "0.6:0.65"]),
    ],
)
def test_other_commands_report_the_solvers_message(tmp_path, monkeypatch, module, name, args):
    # As for simulate: a RuntimeError from the library is one line and exit 1, not a traceback.
    def fails(*a, **k):
        raise RuntimeError(f"{name}: the solver reached max_steps")

    monkeypatch.setattr(importlib.import_module(f"feh_jax.{module}"), name, fails)
    r = CliRunner().invoke(main, [*args, "--out", str(tmp_path / "o")])
    assert r.exit_code == 1 and "the solver reached max_steps" in r.output, r.output
    assert isinstance(r.exception, SystemExit)


@pytest.mark.parametrize("R", [-1e5, 0.0])
def test_a_load_that_is_not_positive_is_refused(model, R):
    """default_piezo_model(-1e5) and power_map with R < 0 gave max_steps or NaN."""
    with pytest.raises(
        ValueError, match=f"default_piezo_model: the load R must be > 0 ohm.*got {R:g}"
    ):
        fj.default_piezo_model(R)
    with pytest.raises(ValueError, match=f"power_map: the load R must be > 0 ohm.*got {R:g}"):
        fj.power_map(fj.default_piezo_model(1e5), [0.63], [1e5, R])


@pytest.mark.parametrize("run", [fj.calibrate, fj.diagnose])
def test_record_speed_in_cm_per_s_is_named_before_any_work(model, table, run):
    # Issue 20: U = 63 (cm/s) failed with "start closer to the data" after the compilation.
    t = np.arange(0.0, 20.0, 1 / 60)
    rec = fj.Record(t=t, w=9e-3 * np.sin(2 * np.pi * 3.6 * t), U=63.0, name="flume_63")
    match = r"record 'flume_63': U = 63 m/s is far outside the force table's 0.567-0.693 m/s.*cm/s"
    with pytest.raises(ValueError, match=match):
        run(model, rec, table, progress=False)
