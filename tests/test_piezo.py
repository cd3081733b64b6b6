"""The piezoelectric patch (feh_jax/_piezo.py) against the Erturk-Inman benchmark, its
limits, closed forms, the energy balance, linear stability and finite differences."""

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import feh_jax as fj
from feh_jax._piezo import Electrical, patch_coupling, plane_stress_constants, unimorph_section

# Erturk & Inman, Smart Mater. Struct. 18 (2009) 025009, Table 1 (brass/PZT-5A unimorph).
EI = dict(L=0.1, b=0.02, h_s=0.5e-3, Y_s=100e9, rho_s=7165.0, h_p=0.4e-3, Y_p=66e9)
EI_D31, EI_EPS33S, EI_RHO_P = -190e-12, 15.93e-9, 7800.0


def zero_table():
    U = np.array([0.5, 2.0])
    a = np.deg2rad([0.0, 20.0])
    return fj.ForceTable(U, a, np.zeros((2, 2)), np.zeros((2, 2)))


def benchmark(n_modes=1, R=np.inf, gamma_scale=1.0, effects=()):
    """The benchmark unimorph as the project's homogeneous beam with the same YI and m."""
    sec = unimorph_section(
        EI["h_s"], EI["Y_s"], EI["h_p"], EI["Y_p"], EI["b"], EI["rho_s"], EI_RHO_P
    )
    c = patch_coupling(EI_D31 * EI["Y_p"], EI_EPS33S, EI["b"], EI["h_p"], sec["h_pc"], EI["L"])
    h = EI["h_s"] + EI["h_p"]
    beam = fj.Beam(
        L=EI["L"], b=EI["b"], h=h, E=sec["YI"] / (EI["b"] * h**3 / 12), rho=sec["m"] / (EI["b"] * h)
    )
    el = Electrical(Gamma=gamma_scale * c["Gamma"], C_p=c["C_p"], x1=0.0, x2=EI["L"], R=R)
    model = fj.Harvester(
        beam=beam, vi=fj.VibrationInducer(m=0.0), effects=effects, n_modes=n_modes, electrical=el
    )
    return model, sec, c


def test_erturk_inman_benchmark_constants():
    model, sec, c = benchmark()
    assert sec["h_pc"] == pytest.approx(0.2945e-3, abs=5e-8)  # paper: 0.2945 mm
    assert c["C_p"] == pytest.approx(79.65e-9, rel=1e-4)  # paper: 79.65 nF
    md = model.modal()
    f_sc = np.sqrt(float(md.K[0, 0] / md.M[0, 0])) / (2 * np.pi)
    f_oc = np.sqrt(float((md.K[0, 0] + md.theta[0] ** 2 / c["C_p"]) / md.M[0, 0])) / (2 * np.pi)
    assert f_sc == pytest.approx(47.81, abs=5e-3)  # paper: 47.81 Hz
    assert f_oc == pytest.approx(48.82, abs=5e-3)  # paper: 48.82 Hz
    # The same frequencies from the vector field's Jacobian (R -> 0 and R = inf).
    for R, f in ((1e-3, f_sc), (np.inf, f_oc)):
        ev = np.asarray(fj.rest_eigenvalues(model.set("electrical.R", R), 1.0, zero_table()))
        osc = ev[np.abs(ev.imag) > 1.0]
        assert np.abs(osc.imag).max() / (2 * np.pi) == pytest.approx(f, rel=1e-6)


def test_plane_stress_constants_closed_form():
    k = plane_stress_constants(-180e-12, 16.1e-12, 1750.0)
    assert k["Y_p"] == pytest.approx(62.11e9, rel=1e-3)
    assert k["e31"] == pytest.approx(-11.18, rel=1e-3)
    # eps33S = eps33T (1 - k31^2), k31^2 = d31^2/(s11E eps33T)
    eT = 1750 * 8.8541878128e-12
    assert k["eps33S"] == pytest.approx(eT * (1 - (180e-12) ** 2 / (16.1e-12 * eT)), rel=1e-12)


def test_open_circuit_stiffening_three_modes():
    """R = inf: the oscillatory eigenvalues are those of M^-1 (K + theta theta^T / C_p)."""
    model, _, c = benchmark(n_modes=3)
    md = model.modal()
    Koc = np.asarray(md.K) + np.outer(md.theta, md.theta) / c["C_p"]
    want = np.sort(np.sqrt(np.linalg.eigvals(np.linalg.solve(md.M, Koc)).real))
    ev = np.asarray(fj.rest_eigenvalues(model, 1.0, zero_table()))
    got = np.sort(ev.imag[ev.imag > 1.0])
    np.testing.assert_allclose(got, want, rtol=1e-9)
    # The stiffening is not diagonal: it is not the one-mode value for each mode.
    diag = np.sqrt(np.diag(Koc) / np.diag(np.asarray(md.M)))
    assert abs(got[0] / diag[0] - 1) > 1e-4


def test_open_circuit_voltage_follows_charge_and_grads_finite():
    """In open circuit C_p V = theta . A exactly (charge conservation), and gradients stay
    finite at R = inf."""
    model = fj.default_model()
    el = Electrical(Gamma=1e-4, C_p=9e-8, x1=0.0, x2=0.026)
    m = model.with_electrical(el)
    tr = fj.simulate(m, 0.63, fj.default_table(), t1=2.0, fs=100.0)
    md = m.modal()
    A = np.asarray(tr.y[:, :1])
    np.testing.assert_allclose(
        np.asarray(tr.out["V"]), (A @ np.asarray(md.theta)) / 9e-8, rtol=1e-7, atol=1e-9
    )
    assert np.all(np.asarray(tr.out["P_el"]) == 0.0)

    def f(G):
        mm = m.set("electrical.Gamma", G)
        return jnp.mean(
            fj.simulate(mm, 0.63, fj.default_table(), t1=1.0, fs=50.0, adaptive=False).out["V"] ** 2
        )

    g = jax.grad(f)(1e-4)
    assert np.isfinite(float(g))


def frf_power(model, omega, F):
    """Mean load power (W) of the linear model under a tip force F sin(omega t), from the
    vector field's Jacobian: y = Re[Y e^{i omega t}], (i omega - J) Y = B F."""
    J, md = fj._model.rest_jacobian(model, zero_table(), 1.0)
    n = model.n_modes
    B = jnp.zeros(model.n_state, dtype=complex).at[n : 2 * n].set(md.Minv @ md.z_tip)
    Y = jnp.linalg.solve(1j * omega * jnp.eye(model.n_state) - J, B * F)
    V = Y[2 * n]
    return 0.5 * jnp.abs(V) ** 2 / model.electrical.R


def closed_form_single_mode(model, omega, F):
    """P(R) and R_opt for M A'' + c A' + K A + theta V = z_L F sin(wt), C_p V' + V/R = theta A'.

    P = w^2 theta^2 R F^2 z_L^2 / (2 |D (1 + i w R C_p) + i w theta^2 R|^2), D = K - M w^2 + i w c,
    maximal at R_opt = |D| / (w |C_p D + theta^2|)."""
    md = model.modal()
    zeta_s = model.effect("structural_damping").zeta_s if model.effects else 0.0
    M, K, th = float(md.M[0, 0]), float(md.K[0, 0]), float(md.theta[0])
    Cp = float(model.electrical.C_p)
    c = 2 * float(zeta_s) * float(md.omega10 / np.sqrt(1 + md.chi)) * M
    D = K - M * omega**2 + 1j * omega * c
    zL = float(md.z_tip[0])

    def P(R):
        return (
            (omega * th * zL * F) ** 2
            * R
            / (2 * abs(D * (1 + 1j * omega * R * Cp) + 1j * omega * th**2 * R) ** 2)
        )

    return P, abs(D) / (omega * abs(Cp * D + th**2))


@pytest.mark.parametrize("gamma_scale", [1.0, 1e-3])
def test_single_mode_frf_and_optimal_load(gamma_scale):
    model, _, c = benchmark(effects=(fj.StructuralDamping(zeta_s=0.02),), gamma_scale=gamma_scale)
    md = model.modal()
    omega = float(jnp.sqrt(md.K[0, 0] / md.M[0, 0]))
    P, R_opt = closed_form_single_mode(model, omega, 1.0)
    for R in (1e2, 1e4, 1e5, 1e6, 1e8):
        assert float(frf_power(model.set("electrical.R", R), omega, 1.0)) == pytest.approx(
            P(R), rel=1e-8
        )
    # The optimum of the model's own FRF by gradient in log R, and d<P>/d log R = 0 there.
    logP = lambda u: jnp.log(frf_power(model.set("electrical.R", jnp.exp(u)), omega, 1.0))
    u = jnp.log(1.0 / (omega * c["C_p"]))
    for _ in range(30):  # Newton on d log P / d u
        g, h = jax.grad(logP)(u), jax.grad(jax.grad(logP))(u)
        u = u - g / h
    assert float(jnp.exp(u)) == pytest.approx(R_opt, rel=1e-8)
    assert abs(float(jax.grad(logP)(u))) < 1e-10
    if gamma_scale < 1:  # weak coupling: R_opt -> 1/(omega C_p)
        assert R_opt * omega * c["C_p"] == pytest.approx(1.0, rel=1e-4)
    else:  # strong coupling moves it measurably away
        assert abs(R_opt * omega * c["C_p"] - 1.0) > 1e-2


def test_harmonic_forcing_time_domain_matches_closed_form():
    """Steady voltage amplitude under the vortex-shedding tip force (a pure sine)."""
    zeta_s, F_v, U, D = 0.05, 0.01, 1.0, 0.016
    model, _, c = benchmark(effects=(fj.StructuralDamping(zeta_s=zeta_s),))
    md = model.modal()
    omega = float(jnp.sqrt(md.K[0, 0] / md.M[0, 0]))
    St = omega * D / (2 * np.pi * U)
    R = 1.0 / (omega * c["C_p"])
    m = model.set("electrical.R", R).with_effect(fj.VortexShedding(F_v=F_v, St=St))
    m = eqx.tree_at(lambda h: h.vi.D, m, D)
    P, _ = closed_form_single_mode(model, omega, F_v)
    tr = fj.simulate(m, U, zero_table(), t1=1.2, fs=4000.0, w0=0.0, rtol=1e-10, atol=1e-12)
    V = np.asarray(tr.out["V"])[-400:]  # the last ~3 periods
    amp = 0.5 * (V.max() - V.min())
    assert amp == pytest.approx(np.sqrt(2 * R * P(R)), rel=2e-3)


def patched_default(R, zeta_s=None, Gamma=1.0e-4):
    m = fj.default_model()
    if zeta_s is not None:
        m = m.with_effect(fj.StructuralDamping(zeta_s=zeta_s))
    el = Electrical(Gamma=Gamma, C_p=8.9e-8, x1=0.0, x2=0.0263, R=R)
    return m.with_electrical(el)


def test_short_circuit_limit_is_the_mechanical_model():
    """R -> 0: the voltage vanishes and the motion converges to the mechanical one, the
    difference falling in proportion to R."""
    tb = fj.default_table()
    w_mech = np.asarray(fj.simulate(fj.default_model(), 0.63, tb, t1=2.0, fs=100.0).w)
    errs = []
    for R in (1e3, 1e2):
        tr = fj.simulate(patched_default(R), 0.63, tb, t1=2.0, fs=100.0)
        errs.append(np.abs(np.asarray(tr.w) - w_mech).max())
    assert errs[1] < 3e-3 * np.abs(w_mech).max()
    assert errs[0] / errs[1] == pytest.approx(10.0, rel=0.05)


def test_energy_over_whole_periods():
    """Fluid input = mechanical dissipation + <V^2/R>, and <P_electromechanical> = -<P_el>."""
    tr = fj.simulate(patched_default(5e5), 0.63, fj.default_table(), t1=20.0, fs=400.0)
    bal = fj.power_balance(tr)
    assert bal["P_el_W"] > 1e-5
    assert bal["electrical_balance_error"] < 1e-3
    fluid = bal["P_f_to_VI_W"] + bal["P_f_to_b_W"] + bal["P_axial_tip_force_W"]
    assert fluid == pytest.approx(bal["P_el_W"], rel=2e-3)
    assert bal["closure_residual"] < 1e-3


def test_electrical_damping_moves_the_galloping_onset():
    """With structural damping an onset exists; the load's electrical damping raises it, and
    simulations on each side of the new onset decay or grow as linear stability says."""
    tb = fj.default_table()
    mech = fj.default_model().with_effect(fj.StructuralDamping(zeta_s=0.2))
    c0 = fj.critical_velocities(mech, 0.5, 0.65, tb)
    pm = patched_default(1.0 / (2 * np.pi * 3.6 * 8.9e-8), zeta_s=0.2, Gamma=5e-5)
    c1 = fj.critical_velocities(pm, 0.5, 0.65, tb)
    assert c0["onset_velocity"] is not None and c1["onset_velocity"] is not None
    assert c1["onset_velocity"] > c0["onset_velocity"] + 1e-3
    U_mid = 0.5 * (c0["onset_velocity"] + c1["onset_velocity"])
    for m, grows in ((mech, True), (pm, False)):
        w = np.asarray(fj.simulate(m, U_mid, tb, t1=20.0, fs=50.0, adaptive=False, dt=5e-3).w)
        late, early = np.abs(w[-100:]).max(), np.abs(w[:100]).max()
        assert (late > early) == grows


def test_gradient_wrt_log_R_matches_finite_differences():
    tb = fj.default_table()
    m = patched_default(5e5)

    def f(u):
        tr = fj.simulate(
            m.set("electrical.R", jnp.exp(u)), 0.63, tb, t1=3.0, fs=50.0, adaptive=False, dt=5e-3
        )
        return jnp.mean(tr.out["P_el"])

    u0 = np.log(5e5)
    g = float(jax.grad(f)(u0))
    h = 1e-6
    fd = (float(f(u0 + h)) - float(f(u0 - h))) / (2 * h)
    assert g == pytest.approx(fd, rel=1e-5)


def test_params_electrical_block(tmp_path):
    d = fj.model_to_dict(fj.default_model())
    assert "electrical" not in d
    d["electrical"] = {"Gamma": 1e-4, "C_p": 9e-8, "x1": 0.0, "x2": 0.026, "R": None}
    m = fj.model_from_dict(d)
    assert np.isinf(float(m.electrical.R)) and m.n_state == 3
    assert fj.model_to_dict(m)["electrical"]["R"] is None
    d["electrical"]["R"] = 1e5
    p = tmp_path / "p.json"
    p.write_text(json.dumps(d))
    m2 = fj.load_params(p)
    assert float(m2.get("electrical.R")) == 1e5
    assert "electrical.R" in m2.parameter_paths()
    assert "electrical.R" not in fj.default_model().parameter_paths()
    with pytest.raises(ValueError, match="no such block"):
        fj.default_model().get("electrical.R")
    bad = [
        ({"R": -1.0}, "electrical.R must be > 0"),
        ({"C_p": 0.0}, "electrical.C_p"),
        ({"x2": 0.2}, "beyond the beam"),
        ({"x1": 0.03}, "x1 < x2"),
        ({"Gamma": "a"}, "electrical.Gamma must be a number"),
        ({"foo": 1.0}, "unknown key electrical.foo"),
    ]
    for change, msg in bad:
        e = dict(d["electrical"], **change)
        with pytest.raises(ValueError, match=msg):
            fj.model_from_dict(dict(d, electrical=e))
    e = dict(d["electrical"])
    del e["C_p"]
    with pytest.raises(ValueError, match="missing key electrical.C_p"):
        fj.model_from_dict(dict(d, electrical=e))


def test_infer_patch_bookkeeping(tmp_path):
    """The inferred patch weighs 2.05 g over the 50-mm width, its block loads, and its
    open-circuit voltage is theta_1 A_1 / C_p for the recorded amplitude."""
    e = fj.infer_patch(out_dir=tmp_path, log=lambda *_: None)
    n = e["nominal"]
    assert 7800.0 * 0.05 * n["h_p_m"] * n["length_m"] == pytest.approx(2.05e-3, rel=1e-12)
    d = json.loads((tmp_path / "electrical.json").read_text())["electrical"]
    m = fj.default_model().with_electrical(Electrical(**dict(d, R=np.inf)))
    md = m.modal()
    V = abs(float(md.theta[0])) * 8.9e-3 / float(md.z_tip[0]) / d["C_p"]
    assert V == pytest.approx(n["V_oc_amplitude_V"], rel=1e-12)
    lo, hi = e["V_oc_amplitude_band_V"]
    assert lo < n["V_oc_amplitude_V"] < hi
    # The shipped electrical.json is what infer_patch writes.
    shipped = json.loads(fj._defaults.data_path("electrical.json").read_text())["electrical"]
    assert shipped.pop("R") is None and d.pop("R") is None
    assert shipped == pytest.approx(d, rel=1e-12)
