"""Validity warnings: each limit against an independent number, and the warnings the
simulation, the sweep and the CLI give."""

import json
import warnings

import numpy as np
import pytest
from click.testing import CliRunner

import feh_jax as fj
from feh_jax._validity import check_values, deflection_limit
from feh_jax.cli import main


def _codes(issues):
    return [i.code for i in issues]


def test_static_divergence_matches_the_eigenvalue_bisection(model, table):
    # Independent: the sweep's bisection on the sign of the rest eigenvalues.
    ref = fj.critical_velocities(model, 0.55, 0.70, table, n=61)["divergence_velocity"]
    d = fj.static_divergence(model, 0.63, table)
    assert d["velocity"] == pytest.approx(ref, rel=1e-6) and not d["past"]
    assert 0 < d["stiffness_fraction"] < 1
    stiff = model.set("effects.fluid_beam_position.beta", 5.0)
    ref5 = fj.critical_velocities(stiff, 0.3, 0.63, table, n=61)["divergence_velocity"]
    d5 = fj.static_divergence(stiff, 0.63, table)
    assert d5["past"] and d5["velocity"] == pytest.approx(ref5, rel=1e-6)


def test_each_limit_fires_just_beyond_it_and_not_before(table):
    base = dict(U=0.63, table=table, L=0.1, w_limit=0.12)
    assert check_values(**base, fraction_outside=0.0, max_rotation_rad=0.1, max_abs_w=0.01) == []
    assert _codes(check_values(**{**base, "U": 0.3})) == ["U_outside_table"]
    assert _codes(check_values(**{**base, "U": 0.7})) == ["U_outside_table"]
    assert _codes(check_values(**base, fraction_outside=0.011)) == ["outside_table"]
    assert check_values(**base, fraction_outside=0.009) == []
    assert _codes(check_values(**base, max_rotation_rad=np.deg2rad(10.1))) == ["tip_rotation"]
    assert check_values(**base, max_rotation_rad=np.deg2rad(9.9)) == []
    assert _codes(check_values(**base, max_abs_w=0.0121)) == ["deflection"]
    assert check_values(**base, max_abs_w=0.0119) == []
    near = check_values(**base, divergence_velocity=0.63 / 0.985)
    assert _codes(near) == ["near_divergence"]
    assert check_values(**base, divergence_velocity=0.63 / 0.975) == []
    past = check_values(**base, divergence_velocity=0.5, past_divergence=True, max_abs_w=0.2)
    assert "diverged" in _codes(past)
    assert "the tip diverged (static divergence at U = 0.5 m/s" in past[0].message
    assert _codes(check_values(**base, solver_ok=False)) == ["solver_failure"]
    i = check_values(**{**base, "U": 0.3})[0]
    assert str(i).startswith("U_outside_table: ") and i.value == 0.3 and i.limit == 0.567


def test_deflection_limit_is_the_rotation_limit_through_the_mode_shape(model):
    # Clamped-free mode 1: theta_tip / (w_tip / L) = 1.3765 (Blevins, the slope of the
    # mode at the tip), so 10 deg of rotation is |w|/L = 0.1745 / 1.3765.
    assert deflection_limit(model) == pytest.approx(np.deg2rad(10) / 1.3765, rel=1e-4)


def test_simulate_warns_outside_the_table_and_not_inside(model, table):
    with warnings.catch_warnings():
        warnings.simplefilter("error", fj.ValidityWarning)
        tr = fj.simulate(model, 0.63, table, t1=5.0, fs=50.0)
    assert fj.validity(model, tr, table) == []
    with pytest.warns(fj.ValidityWarning, match="U = 0.3 m/s lies outside the force table"):
        fj.simulate(model, 0.3, table, t1=2.0, fs=50.0)


def test_a_solver_failure_past_divergence_says_so(model, table):
    stiff = model.set("effects.fluid_beam_position.beta", 5.0)
    with pytest.raises(RuntimeError, match=r"the tip diverged \(static divergence at U = 0.51"):
        fj.simulate(stiff, 0.63, table, t1=10.0, fs=50.0, max_steps=100)
    with pytest.warns(fj.ValidityWarning, match="the tip diverged"):
        fj.simulate(stiff, 0.63, table, t1=10.0, fs=50.0)


def test_records_the_model_cannot_produce(model, table):
    t = np.arange(0, 120, 1 / 60)
    slow = fj.Record(t=t, w=0.075 * np.sin(2 * np.pi * 0.2 * t), U=0.63, name="tunnel")
    issues = fj.check_record(model, slow, table)
    assert _codes(issues) == ["record_amplitude", "record_frequency"]
    assert "an amplitude of 0.075 m against a beam of L = 0.108 m" in issues[0].message
    # The model's linear frequency, independently: the rest eigenvalues' imaginary part.
    f_lin = np.abs(np.linalg.eigvals(np.asarray(fj._model.rest_jacobian(model, table, 0.63)[0])))
    assert fj.linear_frequency(model, 0.63, table) == pytest.approx(
        np.abs(np.imag(np.linalg.eigvals(fj._model.rest_jacobian(model, table, 0.63)[0])))[0]
        / (2 * np.pi)
    )
    assert f_lin.size == 2
    t, w = fj.reconstructed_record()
    assert fj.check_record(model, fj.Record(t=t, w=w, U=0.63), table) == []


def test_sweep_lanes_carry_their_warnings(model, table):
    sw = fj.sweep(model, [0.3, 0.63], table, t1=6.0, critical=False)
    assert any("outside the force table" in m for m in sw.warnings[0])
    assert sw.warnings[1] == [] and sw.to_dict()["warnings"] == sw.warnings


def test_cli_prints_records_and_with_strict_fails(tmp_path):
    out = tmp_path / "s.csv"
    args = ["simulate", "--U", "0.3", "--t1", "2", "--fs", "50", "--out", str(out)]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    assert "warning: U_outside_table" in r.stderr
    assert json.loads(r.stdout.strip().splitlines()[-1])["warnings"][0].startswith("U_outside")
    r = CliRunner().invoke(main, args + ["--strict"])
    assert r.exit_code == 1 and "--strict: 1 validity warning(s)" in r.output
    r = CliRunner().invoke(main, ["simulate", "--t1", "1e7", "--out", str(out)])
    assert r.exit_code != 0 and "GB of memory" in r.output


def test_cli_resample_refuses_a_long_gap_unless_asked(tmp_path):
    t = np.arange(0, 20, 1 / 60)
    w = 0.0089 * np.sin(2 * np.pi * 3.6 * t)
    keep = (t < 8.0) | (t >= 9.5)
    rows = ["t,w"] + [f"{a:.10g},{b:.10g}" for a, b in zip(t[keep], w[keep], strict=True)]
    (tmp_path / "gap.csv").write_text("\n".join(rows) + "\n")
    (tmp_path / "c.json").write_text(json.dumps({"records": [{"file": "gap.csv", "U": 0.63}]}))
    args = ["calibrate", str(tmp_path / "c.json"), "--resample", "--out", str(tmp_path / "o")]
    r = CliRunner().invoke(main, args)
    assert r.exit_code != 0 and "90 missing samples" in r.output and "--max-gap" in r.output


def test_cli_calibrate_says_a_water_tunnel_record_is_outside_the_model(tmp_path):
    """A record at 0.2 Hz and +-75 mm on the 0.108-m beam: warned before the fit starts,
    recorded in calibration.json, and an error with --strict."""
    t = np.arange(0, 120, 1 / 30)
    camp = fj.Campaign("tunnel", (fj.Record(t=t, w=0.075 * np.sin(0.4 * np.pi * t), U=0.63),))
    manifest = fj.save_campaign(camp, tmp_path / "camp")
    out = tmp_path / "cal"
    args = ["calibrate", manifest, "--max-iter", "1", "--no-figures", "--out", str(out)]
    r = CliRunner().invoke(main, args + ["--strict"])
    assert r.exit_code == 1 and "--strict" in r.output
    assert "warning: record_amplitude" in r.stderr
    d = json.loads((out / "calibration.json").read_text())
    codes = [m.split(":")[0] for m in d["warnings"]]
    assert "record_amplitude" in codes and "record_frequency" in codes


def test_old_argument_order_is_a_type_error(model, table):
    """(model, what varies, table=None): the order before it, (model, table, ...), is a
    TypeError naming the new order, raised before any work."""
    t = np.arange(0, 20, 1 / 60)
    rec = fj.Record(t=t, w=0.0089 * np.sin(2 * np.pi * 3.6 * t), U=0.63)
    old = [
        (fj.static_divergence, (0.63,), r"static_divergence\(model, U, table\)"),
        (fj.linear_frequency, (0.63,), r"linear_frequency\(model, U, table\)"),
        (fj.rest_eigenvalues, (0.63,), r"rest_eigenvalues\(model, U, table\)"),
        (fj.critical_velocities, (0.5, 0.7), r"critical_velocities\(model, U_min, U_max, table\)"),
        (fj.rest_bifurcations, (0.5, 0.7), r"rest_bifurcations\(model, p_min, p_max, table\)"),
        (fj.check_run, (None,), r"check_run\(model, traj, table\)"),
        (fj.validity, (None,), r"check_run\(model, traj, table\)"),
        (fj.check_record, (rec,), r"check_record\(model, record, table\)"),
        (fj.check_campaign, (rec,), r"check_campaign\(model, campaign, table\)"),
        (fj.check_fit, (rec,), r"check_fit\(model, campaign, table\)"),
    ]
    for fn, args, match in old:
        with pytest.raises(TypeError, match=match):
            fn(model, table, *args)
    with pytest.raises(TypeError, match="versions up to 0.2 took"):
        fj.static_divergence(model, table, 0.63)
    # The table is optional: the embedded one.
    assert fj.static_divergence(model, 0.63) == fj.static_divergence(model, 0.63, table)
    assert fj.check_record(model, rec) == fj.check_record(model, rec, table)
