"""Design by gradient and power maps (feh_jax/_design.py): finite differences, the grid
check, constraint reporting, the power map's bookkeeping and the CLI."""

import csv
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from click.testing import CliRunner

import feh_jax as fj
from feh_jax.cli import main

SHORT = fj.DesignSettings(t1=16.0, window=6.0, dt=5e-3, steps=14, grid_points=5, grid_halfwidth=0.1)


def test_gradient_of_mean_power_matches_finite_differences():
    """Fixed-step transient: AD of the Hann-weighted mean power in log R and log m equals
    central differences of the same discrete map."""
    tb = fj.default_table()
    m = fj.default_piezo_model(R=4e5)
    s = fj.DesignSettings(t1=6.0, window=3.0)

    def f(u):
        mm = m.set("electrical.R", jnp.exp(u[0])).set("vi.m", jnp.exp(u[1]))
        return jnp.log(fj.transient_steady_state(mm, 0.63, s, tb)["P_el"])

    u0 = jnp.array([np.log(4e5), np.log(float(m.vi.m))])
    g = np.asarray(jax.grad(f)(u0))
    # Steps near 1e-8 relative: the C1 table makes the map piecewise smooth at larger scales
    # (README, Gradients), where AD and differences agree to about 2e-4.
    h = 1e-7
    for i in range(2):
        e = jnp.zeros(2).at[i].set(h)
        fd = (float(f(u0 + e)) - float(f(u0 - e))) / (2 * h)
        assert g[i] == pytest.approx(fd, rel=3e-4, abs=1e-8)


def test_optimal_load_found_and_confirmed_by_grid():
    tb = fj.default_table()
    res = fj.optimize_design(
        fj.default_piezo_model(R=8e5), 0.63, ["electrical.R"], tb, settings=SHORT
    )
    g = res.grid_check["electrical.R"]
    assert g["confirmed"], g
    assert res.objective_W > res.baseline_W
    assert set(res.constraints) == {"max_abs_alpha_r", "tip_rotation", "static_divergence_margin"}
    for c in res.constraints.values():
        assert {"value", "bound", "active", "violated"} <= set(c)
        assert not c["violated"]
    # The optimum is interior: the grid's ends are lower than it by more than the tolerance.
    P = np.asarray(g["P_el_W"])
    assert P[len(P) // 2] > (1 + 1e-3) * max(P[0], P[-1])
    d = res.to_dict()
    assert {"parameters", "objective_W", "baseline_W", "constraints", "grid_check"} <= set(d)


def test_power_map_bookkeeping():
    tb = fj.default_table()
    m = fj.default_piezo_model(R=4e5)
    pm = fj.power_map(m, [0.6, 0.63], [1e5, 3e5, 1e6], tb, t1=12.0, fs=50.0, dt=5e-3)
    assert pm["P_el_W"].shape == (2, 3)
    ok = pm["status"] == "ok"
    assert ok.any()
    q = 0.5 * 1000.0 * np.asarray(pm["U"])[:, None] ** 3 * 0.016 * 0.05
    np.testing.assert_allclose(pm["efficiency"][ok], (pm["P_el_W"] / q)[ok], rtol=1e-12)
    for i in range(2):
        if pm["R_opt_ohm"][i] is not None:
            assert 1e5 < pm["R_opt_ohm"][i] < 1e6


def test_cli_simulate_writes_voltage(tmp_path):
    d = fj.model_to_dict(fj.default_piezo_model(R=4e5))
    p = tmp_path / "params.json"
    p.write_text(json.dumps(d))
    out = tmp_path / "sim.csv"
    r = CliRunner().invoke(
        main, ["simulate", "--params", str(p), "--t1", "2", "--fs", "50", "--out", str(out)]
    )
    assert r.exit_code == 0, r.output
    rows = list(csv.DictReader(open(out)))
    assert {"V", "P_el"} <= set(rows[0])
    V = np.array([float(x["V"]) for x in rows])
    P = np.array([float(x["P_el"]) for x in rows])
    np.testing.assert_allclose(P, V**2 / 4e5, rtol=1e-8, atol=1e-18)


def test_cli_optimize_errors(tmp_path):
    r = CliRunner().invoke(main, ["optimize", "--U", "-1", "--out", str(tmp_path)])
    assert r.exit_code != 0 and "--U" in r.output
    r = CliRunner().invoke(
        main, ["optimize", "--free", "electrical.foo", "--t1", "4", "--out", str(tmp_path)]
    )
    assert r.exit_code != 0 and "electrical.foo" in r.output


def test_design_start_matches_an_open_circuit_to_its_capacitance(table):
    """No patch: the default one is attached; an open circuit starts from the matched load
    R = 1/(omega C_p) at its own oscillation frequency; a finite load is kept."""
    said = []
    m = fj.design_start(fj.default_model(), 0.63, table, t1=12.0, log=said.append)
    open_circuit = fj.default_model().with_electrical(fj.default_electrical())
    f = fj.oscillation(fj.simulate(open_circuit, 0.63, table, t1=12.0, fs=100.0, w0=5e-3))
    R0 = 1.0 / (2 * np.pi * f["frequency_Hz"] * float(m.electrical.C_p))
    assert float(m.electrical.R) == pytest.approx(R0, rel=1e-12)
    assert len(said) == 2 and "default PZT patch" in said[0] and "open circuit" in said[1]
    loaded = fj.default_piezo_model(R=4e5)
    assert fj.design_start(loaded, 0.63, table) is loaded


def test_old_argument_order_is_a_type_error():
    """(model, table, U, ...) was the order up to 0.2: now (model, U, ..., table=None)."""
    tb = fj.default_table()
    m = fj.default_piezo_model(R=4e5)
    with pytest.raises(TypeError, match=r"optimize_design\(model, U, free, table\)"):
        fj.optimize_design(m, tb, 0.63, ["electrical.R"])
    with pytest.raises(TypeError, match=r"power_map\(model, U, R, table\).*up to 0.2"):
        fj.power_map(m, tb, [0.63], [1e5])
    with pytest.raises(TypeError, match="transient_steady_state"):
        fj.transient_steady_state(m, tb, 0.63, fj.DesignSettings())
    with pytest.raises(TypeError, match="table must be a ForceTable"):
        fj.power_map(m, [0.63], [1e5], "table.csv")


def test_cli_optimize_writes_the_figure_it_documents(tmp_path):
    """optimize.png was documented and never written (design_figure did not save)."""
    args = ["optimize", "--steps", "1", "--t1", "4", "--out", str(tmp_path / "o")]
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    assert (tmp_path / "o" / "optimize.png").stat().st_size > 10_000
    assert (tmp_path / "o" / "optimize.json").exists()
