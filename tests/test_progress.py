"""Progress on stderr: plain lines and a final summary in a log, a tqdm bar on a terminal."""

import io
import re

import numpy as np
import pytest

from feh_jax._progress import Progress


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_log_gets_plain_lines_and_a_final_summary():
    log = io.StringIO()
    with Progress(100, "calibrate", stream=log, log_every=0.0) as bar:
        for k in range(1, 51):
            bar.update(k, loss=1.0 / k)
    lines = log.getvalue().splitlines()
    assert "\r" not in log.getvalue()
    assert lines[0].startswith("calibrate 1/100")
    assert len(lines) == 51  # one per update (log_every=0), and the summary
    assert lines[-1].startswith("calibrate: 50/100 in ") and "loss=0.02" in lines[-1]


def test_log_lines_are_throttled_and_close_once():
    log = io.StringIO()
    bar = Progress(10, "sweep", stream=log, log_every=1e9)
    for k in range(1, 11):
        bar.update(k)
    bar.close("done")
    bar.close("again")
    lines = log.getvalue().splitlines()
    assert len(lines) == 2 and lines[-1].endswith("; done")


def test_terminal_gets_a_tqdm_bar_and_disabled_is_silent():
    tty = _Tty()
    with Progress(4, "diagnose", stream=tty) as bar:
        for k in range(1, 5):
            bar.update(k, chi2=3.0)
    text = tty.getvalue()
    assert "\r" in text and "4/4" in text and text.rstrip().splitlines()[-1].startswith("diagnose:")
    quiet = io.StringIO()
    with Progress(4, "x", stream=quiet, enabled=False) as bar:
        bar.update(2)
    assert quiet.getvalue() == ""


def test_simulate_progress_bar_same_result(model, table, capfd):
    import numpy as np

    import feh_jax as fj

    kw = dict(t1=2.0, fs=20.0, adaptive=False, dt=1e-2)
    quiet = fj.simulate(model, 0.6, table, **kw)
    shown = fj.simulate(model, 0.6, table, progress=True, **kw)
    np.testing.assert_array_equal(np.asarray(shown.w), np.asarray(quiet.w))
    assert "100.00%" in capfd.readouterr().err


@pytest.mark.parametrize(
    "module, name, args",
    [
        ("_simulate", "simulate", ["simulate", "--t1", "0.2", "--out"]),
        ("_sweep", "sweep", ["sweep", "--U", "0.6:0.65:2", "--no-figures", "--out"]),
        (
            "_harvester_continuation",
            "harvester_continuation",
            ["continue", "--U", "0.6:0.65", "--out"],
        ),
        ("_design", "design_start", ["optimize", "--steps", "1", "--no-figures", "--out"]),
    ],
)
def test_long_commands_say_what_they_do_before_the_work(tmp_path, monkeypatch, module, name, args):
    """sweep, continue and simulate printed nothing for minutes: a stage line on stderr comes
    before the library's work starts (here the work fails at once)."""
    import importlib

    from click.testing import CliRunner

    from feh_jax.cli import main

    def work(*a, **k):
        raise RuntimeError("stopped here")

    monkeypatch.setattr(importlib.import_module(f"feh_jax.{module}"), name, work)
    r = CliRunner().invoke(main, [*args, str(tmp_path / "o")])
    assert r.exit_code == 1
    line = re.search(rf"feh-jax {args[0]} \[\d+\.\d s\]: compiling", r.stderr)
    assert line and line.start() < r.stderr.index("stopped here"), r.stderr


def test_lines_count_from_the_call_and_the_first_comes_at_once():
    """calibrate said "3/100 in 6.2 s" after a 209-s run: the seconds counted from its first
    iteration. With `t0` they count from the call, and `first` is written at once."""
    import time

    log = io.StringIO()
    bar = Progress(10, "calibrate", stream=log, t0=time.perf_counter() - 100.0, first="compiling")
    assert re.fullmatch(r"calibrate 0/10 100\.\ds: compiling\n", log.getvalue())
    bar.update(3, loss=0.5)
    bar.close()
    assert re.search(r"calibrate: 3/10 in 100\.\ds", log.getvalue().splitlines()[-1])
    tty = _Tty()
    Progress(10, "calibrate", stream=tty, t0=time.perf_counter() - 100.0).close()
    assert "01:40" in tty.getvalue()  # the bar's clock from t0 as well


class _Timed(io.StringIO):
    """stderr that remembers when each line was written."""

    def __init__(self):
        super().__init__()
        self.times = []

    def write(self, s):
        import time

        self.times.append((time.perf_counter(), s))
        return super().write(s)


def test_calibrate_counts_all_its_time(model, table, monkeypatch):
    """The first line within seconds of the call, before compiling; the last counts all of
    the call's time (diagnose's bar takes the same `t0` and `first`)."""
    import sys
    import time

    import feh_jax as fj

    camp = fj.synthetic_campaign(model, table, (0.63,), T=14.0, fs=60.0, noise=2e-4, seed=3)
    runs = (("calibrate", lambda: fj.calibrate(model, camp, table=table, max_iter=2)),)
    for name, call in runs:
        err = _Timed()
        monkeypatch.setattr(sys, "stderr", err)
        t0 = time.perf_counter()
        call()
        wall = time.perf_counter() - t0
        monkeypatch.undo()
        mine = [(t, s) for t, s in err.times if s.startswith(name)]
        assert mine and mine[0][0] - t0 < 2.0 and " 0/" in mine[0][1], err.getvalue()
        last = re.search(rf"{name}: \d+/\d+ in (\d+\.\d)s", mine[-1][1])
        assert last and float(last.group(1)) >= 0.9 * wall - 0.1, (err.getvalue(), wall)


@pytest.mark.parametrize("module, name", [("_calibrate", "calibrate"), ("_diagnose", "diagnose")])
def test_fits_say_what_they_do_before_the_work(tmp_path, monkeypatch, model, table, module, name):
    import importlib

    from click.testing import CliRunner

    import feh_jax as fj
    from feh_jax.cli import main

    def work(*a, **k):
        raise RuntimeError("stopped here")

    t = np.arange(0.0, 20.0, 1 / 60.0)
    rec = fj.Record(t=t, w=9e-3 * np.sin(2 * np.pi * 3.6 * t), U=0.63, name="sine")
    manifest = fj.save_campaign(fj.Campaign("sine", (rec,)), tmp_path / "camp")
    monkeypatch.setattr(importlib.import_module(f"feh_jax.{module}"), name, work)
    r = CliRunner().invoke(
        main, [name, str(manifest), "--no-figures", "--out", str(tmp_path / "o")]
    )
    assert r.exit_code == 1
    line = re.search(rf"feh-jax {name} \[\d+\.\d s\]: compiling", r.stderr)
    assert line and line.start() < r.stderr.index("stopped here"), r.stderr
