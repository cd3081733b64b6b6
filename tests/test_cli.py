"""The command line: reproduce (end to end), defaults, simulate, and its error messages."""

import csv
import json

import numpy as np
import pytest
from click.testing import CliRunner

from feh_jax.cli import main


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
    for fig in ("fig4_record.png", "fig5_comparison.png", "fig7_power.png"):
        assert (out / fig).stat().st_size > 10_000
    assert "paper" in text and "feh_jax" in text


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
