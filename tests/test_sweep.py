"""Sweeps: per-lane status, linear stability against the sweep, grids, sharding, outputs."""

import dataclasses
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import feh_jax as fj

U = np.linspace(0.58, 0.68, 6)


@pytest.fixture(scope="module")
def swept(model, table):
    return fj.sweep(model, U, table, t1=20.0)


def test_statuses_and_no_nan_sinks(swept):
    assert set(swept.status) <= set(fj.STATUS)
    ok = np.array([s == "ok" for s in swept.status])
    assert ok.sum() >= 3 and "static_divergence" in swept.status
    assert np.all(np.isfinite(swept.amplitude_m[ok])) and np.all(swept.frequency_Hz[ok] > 0)
    # The frequency falls towards divergence, where the beta term eats the stiffness.
    f = swept.frequency_Hz[ok]
    assert np.all(np.diff(f) < 0)


def test_linear_divergence_velocity_matches_the_sweep(swept):
    Ud = swept.divergence_velocity
    last_ok = swept.U[[s == "ok" for s in swept.status]].max()
    first_div = swept.U[[s == "static_divergence" for s in swept.status]].min()
    assert last_ok < Ud < first_div
    # Independent check: beta_div(U_d) equals the model's beta at the divergence speed.
    bdiv = float(fj.divergence_beta(fj.default_model(), fj.default_table(), Ud))
    assert bdiv == pytest.approx(3.11, rel=1e-6)


def test_onset_velocity_with_structural_damping(model, table):
    damped = model.with_effect(fj.StructuralDamping(zeta_s=0.2))
    c = fj.critical_velocities(damped, 0.3, 0.66, table)
    Uo = c["onset_velocity"]
    assert Uo is not None and 0.3 < Uo < 0.66
    # A small start: above the linear onset the nonlinear system may hold a limit cycle.
    res = fj.sweep(damped, [Uo - 0.08, Uo + 0.04], table, t1=20.0, w0=1e-5, critical=False)
    assert res.status[0] == "decayed" or res.status[0] == "left_table"
    assert res.amplitude_m[0] < 1e-7
    assert res.status[1] in ("ok", "left_table") and res.amplitude_m[1] > 1e-4


def test_default_is_unstable_at_every_speed(swept):
    """The paper's gamma term is U-independent negative damping: no onset in range."""
    assert swept.onset_velocity is None and swept.onset_below_range


def test_grid_over_other_parameters(model, table):
    res = fj.sweep(model, [0.6, 0.63], table, beta=[2.8, 3.0, 3.11], t1=15.0)
    assert res.grid_shape == (2, 3) and len(res.status) == 6
    assert list(res.axes["beta"]) == [2.8, 3.0, 3.11, 2.8, 3.0, 3.11]
    with pytest.raises(ValueError, match="U must be > 0"):
        fj.sweep(model, [-0.1, 0.6], table)
    with pytest.raises(ValueError, match="non-finite"):
        fj.sweep(model, [0.6], table, beta=[np.nan])


def test_outputs(swept, tmp_path):
    swept.save_json(tmp_path / "s.json")
    d = json.loads((tmp_path / "s.json").read_text())
    assert {
        "U",
        "amplitude_m",
        "frequency_Hz",
        "status",
        "onset_velocity",
        "divergence_velocity",
    } <= set(d)
    swept.save_npz(tmp_path / "s.npz")
    z = np.load(tmp_path / "s.npz")
    assert np.allclose(z["axis_U"], U, equal_nan=True)


def test_sharded_sweep_is_identical_to_single_device(tmp_path, swept):
    code = textwrap.dedent(f"""
        import json, numpy as np, jax
        import feh_jax as fj
        assert len(jax.devices()) == 2, jax.devices()
        r = fj.sweep(fj.default_model(), np.linspace(0.58, 0.68, 6), fj.default_table(), t1=20.0)
        json.dump({{"n": r.n_devices, "a": [float(x) for x in r.amplitude_m],
                    "f": [float(x) for x in r.frequency_Hz], "s": r.status}},
                  open({str(tmp_path / "out.json")!r}, "w"))
    """)
    env = dict(
        os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu"
    )
    subprocess.run([sys.executable, "-c", code], check=True, env=env, timeout=600)
    d = json.loads((tmp_path / "out.json").read_text())
    assert d["n"] == 2 and d["s"] == swept.status
    np.testing.assert_array_equal(np.array(d["a"]), swept.amplitude_m)
    np.testing.assert_array_equal(np.array(d["f"]), swept.frequency_Hz)
    assert dataclasses.is_dataclass(swept)


def test_new_lane_count_and_values_do_not_recompile(model, table, compiles):
    # 5 then 7 lanes (one 8-lane bucket), new speeds, a new t1 in the same sample bucket and
    # a new step: the lanes' program compiles at most once, and each lane's result does not
    # depend on the padding lanes around it.
    with compiles() as c:
        a = fj.sweep(model, np.linspace(0.58, 0.62, 5), table, t1=4.0, critical=False)
        b = fj.sweep(model, np.linspace(0.57, 0.63, 7), table, t1=4.4, dt=9e-3, critical=False)
    assert c.count("_run_lanes") <= 1, c.names
    assert len(a.status) == 5 and len(b.status) == 7
    one = fj.sweep(model, [0.62], table, t1=4.0, critical=False)
    assert one.amplitude_m[0] == pytest.approx(a.amplitude_m[-1], rel=1e-12)


def test_beside_lanes_runs_once_in_a_thread_after_dispatch(model, table, monkeypatch):
    import threading

    from feh_jax import _beside_lanes, _sweep

    seen = []
    dispatched = _sweep._run_lanes

    def run_lanes(*args):
        out = dispatched(*args)
        seen.append("dispatched")
        return out

    monkeypatch.setattr(_sweep, "_run_lanes", run_lanes)
    done = threading.Event()

    def work():
        seen.append(threading.current_thread() is threading.main_thread())
        done.set()

    _beside_lanes.beside_lanes(work)
    fj.sweep(model, [0.62], table, t1=4.0, critical=False)
    assert done.wait(10.0)
    assert seen == ["dispatched", False]  # after the lanes' dispatch, off the main thread
    assert _beside_lanes._BESIDE == []
    fj.sweep(model, [0.62], table, t1=4.0, critical=False)
    assert seen == ["dispatched", False, "dispatched"]  # once: not run by the next sweep


def test_open_circuit_patch_lane_status_agrees_with_rest_bifurcations(table):
    """A patch in open circuit stiffens the beam by theta theta^T / C_p: the sweep's lane
    status, its divergence velocity, static_divergence and rest_bifurcations all carry the
    stiffening (one margin formula, feh_jax._stability) and agree on one divergence speed,
    0.683 m/s against the short-circuit 0.661 m/s."""
    pm = fj.default_piezo_model()  # R = None: open circuit
    assert bool(pm.electrical.open_circuit)
    U_div = fj.static_divergence(pm, 0.63, table)["velocity"]
    short = fj.static_divergence(fj.default_model(), 0.63, table)["velocity"]
    assert U_div > short + 0.01
    bifs = fj.rest_bifurcations(pm, 0.6, 0.75, table, n=61)
    assert [b["p"] for b in bifs if b["type"] == "divergence"] == [pytest.approx(U_div, rel=1e-6)]
    # Lanes between the short- and the open-circuit divergence speeds tell them apart.
    res = fj.sweep(pm, [short + 0.005, U_div - 0.005, U_div + 0.005], table, t1=2.0)
    assert res.divergence_velocity == pytest.approx(U_div, rel=1e-6)
    assert [s == "static_divergence" for s in res.status] == [False, False, True]


def test_amplitude_means_the_fundamental_for_every_method(model, table):
    """`amplitude_m` is the fundamental for transient and orbit lanes alike (they were 6.5 %
    apart when orbit lanes reported half peak to peak); `half_peak_to_peak_m` is in every lane."""
    tr = fj.sweep(model, [0.63], table, t1=30.0, critical=False)
    orb = fj.sweep(model, [0.63], table, t1=5.0, method="orbit", n_steps=64, critical=False)
    assert orb.method_used == ["orbit"]
    assert orb.amplitude_m[0] == pytest.approx(tr.amplitude_m[0], rel=5e-3)
    assert orb.half_peak_to_peak_m[0] == pytest.approx(tr.half_peak_to_peak_m[0], rel=5e-3)
    assert orb.half_peak_to_peak_m[0] > 1.03 * orb.amplitude_m[0]
    assert "half_peak_to_peak_m" in tr.to_dict()
