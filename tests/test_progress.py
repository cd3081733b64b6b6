"""Progress on stderr: plain lines and a final summary in a log, a tqdm bar on a terminal."""

import io
import re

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
