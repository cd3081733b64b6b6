"""The command line: reproduce (end to end), defaults, simulate, and its error messages."""

import csv
import fnmatch
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner

from feh_jax._run_folder import WRITES
from feh_jax.cli import main


def _finished(out, command):
    """The run's manifest (tests/test_outputs.py): finished, and every file it lists one
    that its command declares (so that a refusal and --overwrite know them)."""
    m = json.loads((out / "run.json").read_text())
    assert m["finished"] is True and m["command"] == command
    names = [f["name"] for f in m["files"]]
    assert names and all(any(fnmatch.fnmatchcase(n, p) for p in WRITES[command]) for n in names)
    return m


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    out = tmp_path_factory.mktemp("rep")
    r = CliRunner().invoke(main, ["reproduce", "--out", str(out)])
    assert r.exit_code == 0, r.output
    return out, json.loads((out / "reproduce.json").read_text()), r.output


def test_reproduce_json_and_acceptance(reproduced):
    out, res, text = reproduced
    eq = res["equivalent_beam"]
    for k, v in {"E": 234e9, "rho": 7171.0, "h": 0.316e-3}.items():
        assert abs(eq[k] / v - 1) < 5e-3
    assert eq["b"] == 0.05
    for k in ("beta1L", "z1_L", "dz1_L", "N11", "N12", "chi", "zeta", "omega10"):
        assert np.isfinite(res["modal"][k])
    pp = res["paper_parameters"]
    assert pp["gamma"] == 0.0626 and pp["beta"] == 3.11
    assert abs(pp["frequency_Hz"] / 3.6 - 1) < 0.01
    assert abs(pp["amplitude_m"] / 0.0089 - 1) < 0.03
    pb = res["power_balance"]
    assert {"P_f_to_b_W", "P_f_to_VI_W", "relative_error"} <= set(pb)
    assert np.isfinite(pb["relative_error"])
    va = res["validity"]
    assert {"max_abs_alpha_r_deg", "max_tip_rotation_deg", "fraction_outside_table"} <= set(va)
    assert va["max_abs_alpha_r_deg"] < 20
    assert res["warnings"] == []  # the paper's run and its calibration are inside the model
    for fig in ("fig4_record.png", "fig5_comparison.png", "fig7_power.png"):
        assert (out / fig).stat().st_size > 10_000
    assert "paper" in text and "feh_jax" in text
    assert len(_finished(out, "reproduce")["files"]) == 4


def test_defaults_then_simulate(tmp_path):
    r = CliRunner().invoke(main, ["defaults", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    sim = tmp_path / "sim.csv"
    r = CliRunner().invoke(
        main,
        [
            "simulate",
            "--params",
            str(tmp_path / "params.json"),
            "--table",
            str(tmp_path / "force_table.csv"),
            "--U",
            "0.63",
            "--t1",
            "3",
            "--w0",
            "0.001",
            "--fs",
            "100",
            "--out",
            str(sim),
        ],
    )
    assert r.exit_code == 0, r.output
    rows = list(csv.DictReader(sim.open()))
    assert len(rows) == 301 and rows[0]["t"] == "0" and float(rows[0]["w"]) == pytest.approx(1e-3)
    assert json.loads(r.output.strip().splitlines()[-1])["samples"] == 301


def test_simulate_errors(tmp_path):
    p = tmp_path / "p.json"
    p.write_text(json.dumps({"beam": {"L": -1}}))
    r = CliRunner().invoke(main, ["simulate", "--params", str(p), "--out", str(tmp_path / "s.csv")])
    assert r.exit_code != 0 and "beam" in r.output
    r = CliRunner().invoke(main, ["simulate", "--U", "-1", "--out", str(tmp_path / "s.csv")])
    assert r.exit_code != 0 and "--U must be > 0" in r.output


def test_reproduce_calibrates_on_the_reconstructed_record(reproduced):
    _, res, text = reproduced
    c = res["calibration"]
    assert c["start"]["gamma"] != 0.0626 and c["start"]["beta"] != 3.11
    assert c["frequency_error"] < 1e-3 and c["amplitude_error"] < 0.02
    assert abs(c["gamma"] / 0.0626 - 1) < 0.05 and abs(c["beta"] / 3.11 - 1) < 0.05
    assert "calibrated gamma" in text


def test_calibrate_and_sweep_commands(tmp_path):
    import feh_jax as fj

    t, w = fj.reconstructed_record()
    camp = fj.Campaign("c", (fj.Record(t=t, w=w, U=0.63, name="fig4"),))
    manifest = fj.save_campaign(camp, tmp_path / "camp")
    out = tmp_path / "cal"
    r = CliRunner().invoke(main, ["calibrate", manifest, "--free", "gamma,beta", "--out", str(out)])
    assert r.exit_code == 0, r.output
    d = json.loads((out / "calibration.json").read_text())
    assert {
        "parameters",
        "uncertainty",
        "loss_initial",
        "loss_final",
        "records",
        "wall_time_s",
    } <= set(d)
    assert {
        "U",
        "frequency_measured_Hz",
        "frequency_model_Hz",
        "amplitude_measured_m",
        "amplitude_model_m",
    } <= set(d["records"][0])
    assert (out / "fig5_record00.png").exists()
    assert d["warnings"] == []  # the paper's record, fitted: inside every validity limit
    m = _finished(out, "calibrate")
    assert {"campaign", "record:00_fig4.csv"} <= set(m["inputs"])
    # --overwrite: the folder holds the run above (refused without it, tests/test_outputs.py).
    args = ["calibrate", manifest, "--free", "nonsense", "--out", str(out), "--overwrite"]
    r = CliRunner().invoke(main, args)
    assert r.exit_code != 0 and "cannot calibrate" in r.output
    assert _finished(out, "calibrate") == m  # a failed --overwrite leaves the earlier run
    out = tmp_path / "sw"
    r = CliRunner().invoke(main, ["sweep", "--U", "0.60:0.66:4", "--t1", "15", "--out", str(out)])
    assert r.exit_code == 0, r.output
    d = json.loads((out / "sweep.json").read_text())
    assert len(d["U"]) == 4 and d["U"][0] == 0.6 and d["U"][-1] == 0.66
    assert {
        "amplitude_m",
        "frequency_Hz",
        "status",
        "onset_velocity",
        "divergence_velocity",
    } <= set(d)
    assert (out / "sweep.png").exists() and (out / "sweep.npz").exists()
    _finished(out, "sweep")
    # 0.66 m/s is within 2 % of static divergence (0.6608 m/s); 0.60 m/s is not.
    assert len(d["warnings"]) == 4 and d["warnings"][0] == []
    assert any(m.startswith("near_divergence") for m in d["warnings"][-1])
    r = CliRunner().invoke(main, ["sweep", "--U", "a:b", "--out", str(out)])
    assert r.exit_code != 0


def test_diagnose_command(tmp_path, model, table):
    """`feh-jax diagnose` on a saved campaign with a hidden lift offset: the documented JSON
    keys, the params.json of the final model and the figures."""
    import feh_jax as fj

    truth = model.with_effect(fj.LiftOffset(F_0=2e-3))
    camp = fj.synthetic_campaign(truth, table, (0.59, 0.63), T=14.0, fs=60.0, seed=8)
    manifest = fj.save_campaign(camp, tmp_path / "camp")
    out = tmp_path / "diag"
    args = ["diagnose", str(manifest), "--out", str(out), "--window", "6", "--transient", "2"]
    r = CliRunner().invoke(main, args + ["--candidates", "lift_offset"])
    assert r.exit_code == 0, r.output
    d = json.loads((out / "diagnosis.json").read_text())
    assert d["named_effects"] == ["lift_offset"]
    step = d["steps"][0]
    for k in ("effect", "coefficients", "uncertainty", "loss_before", "loss_after", "score"):
        assert k in step
    assert d["gap_final"]["chi2"] < d["gap_initial"]["chi2"] and d["verdict"]
    assert "lift_offset" in json.loads((out / "params.json").read_text())["effects"]
    for f in ("disagreement.png", "spectra.png", "gap.png"):
        assert (out / f).stat().st_size > 0
    _finished(out, "diagnose")
    r = CliRunner().invoke(main, ["diagnose", str(manifest), "--out", str(out), "--overwrite"])
    assert r.exit_code != 0 and "fewer than two windows" in r.output
    # The step reaches the diagnosis (the one check of DiagnoseSettings.dt).
    r = CliRunner().invoke(main, args + ["--overwrite", "--dt", "-0.01"])
    assert r.exit_code != 0 and "dt must be a step > 0 s, got -0.01" in r.output


def test_console_script_outputs_and_exit_codes(tmp_path):
    # The console script (`_feh_jax_cli:main`): its files whole, its messages printed, its
    # exit codes click's, and equinox's checks as NaN in its process (not host callbacks).
    def cli(*args):
        return subprocess.run(
            [sys.executable, "-m", "_feh_jax_cli", *args],
            capture_output=True,
            text=True,
            env={k: v for k, v in os.environ.items() if k != "EQX_ON_ERROR"},
        )

    r = cli("defaults", "--out", str(tmp_path / "d"))
    assert r.returncode == 0, r.stderr
    assert "wrote" in r.stderr and "EQX_ON_ERROR" not in r.stderr  # no cache warning
    params = json.loads((tmp_path / "d" / "params.json").read_text())
    rows = list(csv.reader((tmp_path / "d" / "force_table.csv").open()))
    assert params and len(rows) > 10 and all(len(x) == len(rows[0]) for x in rows)
    r = cli("simulate", "--U", "abc", "--out", str(tmp_path / "s.csv"))
    assert r.returncode == 2 and "Invalid value" in r.stderr  # a usage error
    r = cli("simulate", "--U", "-1", "--out", str(tmp_path / "s.csv"))
    assert r.returncode == 1 and "--U must be > 0" in r.stderr  # a ClickException
    r = cli("--version")
    assert r.returncode == 0 and "version" in r.stdout


def test_cli_stores_programs_by_default(tmp_path):
    # The console script stores its main programs (jax.export) beside the compilation cache:
    # a second call loads them. FEH_JAX_STORE_PROGRAMS=0 turns that off.
    def sim(cache, **env):
        base = {k: v for k, v in os.environ.items() if not k.startswith(("FEH_JAX_", "EQX_"))}
        args = ["simulate", "--U", "0.61", "--t1", "1.5", "--out", str(tmp_path / "s.csv")]
        r = subprocess.run(
            [sys.executable, "-m", "_feh_jax_cli", *args],
            capture_output=True,
            text=True,
            env={**base, "FEH_JAX_CACHE_DIR": str(cache), **env},
        )
        assert r.returncode == 0, r.stderr
        return sorted(p.name for p in (cache / "exported").glob("*.exported"))

    stored = sim(tmp_path / "on")
    assert any(n.startswith("_solve_impl-") for n in stored), stored
    assert sim(tmp_path / "on") == stored  # loaded, not stored again under another key
    assert sim(tmp_path / "off", FEH_JAX_STORE_PROGRAMS="0") == []
