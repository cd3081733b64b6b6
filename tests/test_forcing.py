"""Quasi-steady forcing: Eqs. 7-10 against an independent vector computation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import feh_jax as fj


def _vector_reference(table, U, dw, slope):
    """Eqs. 7-10 literally, with explicit unit vectors and numpy's sign."""
    Ur_vec = np.array([-U, -dw])
    Ur = np.linalg.norm(Ur_vec)
    alpha_r = np.arctan(slope) - np.arcsin(dw / Ur)
    i_r = np.array([U, dw]) / Ur
    k_r = -np.sign(alpha_r) * np.array([-dw, U]) / Ur
    FD, FL = (float(v) for v in table(Ur, abs(alpha_r)))
    F = -FD * i_r + FL * k_r
    return F[0], F[1], Ur, alpha_r


@pytest.mark.parametrize(
    "dw,slope", [(0.1, 0.05), (-0.15, 0.1), (0.05, -0.08), (-0.2, -0.02), (0.0, 0.1)]
)
def test_matches_vector_form(table, dw, slope):
    f = fj.quasi_steady_force(table, table.interpolator(), 0.63, dw, slope)
    Fl, Ft, Ur, ar = _vector_reference(table, 0.63, dw, slope)
    assert float(f["U_r"]) == pytest.approx(Ur, rel=1e-14)
    assert float(f["alpha_r"]) == pytest.approx(ar, rel=1e-12)
    assert float(f["F_l"]) == pytest.approx(Fl, rel=1e-10)
    assert float(f["F_t"]) == pytest.approx(Ft, rel=1e-10)


def test_galloping_sign_convention(table):
    """At rest position, a tip moving up sees alpha_r < 0 and a lift along its velocity."""
    f = fj.quasi_steady_force(table, table.interpolator(), 0.63, 0.05, 0.0)
    assert float(f["alpha_r"]) < 0
    lift_part = float(f["F_t"]) + float(table(f["U_r"], -f["alpha_r"])[0]) * 0.05 / float(f["U_r"])
    assert lift_part > 0
    assert float(f["F_l"]) < 0  # drag pushes the tip towards the clamp


def test_gradients_finite_at_zero(table):
    interp = table.interpolator()
    g = jax.grad(lambda v: fj.quasi_steady_force(table, interp, 0.63, v[0], v[1])["F_t"])
    gv = g(jnp.zeros(2))
    assert np.all(np.isfinite(gv)) and abs(float(gv[0])) > 0


def _with_zero_incidence_lift(table, FL0):
    return fj.ForceTable(table.U, table.alpha, table.F_D, table.F_L + FL0)


def test_smooth_sign_width_does_not_change_results(model, table):
    """Only a non-zero F_L(U, 0) meets the smoothed sgn; halving or doubling its width
    leaves the limit cycle unchanged (default table: no effect at all)."""
    import dataclasses

    tb = _with_zero_incidence_lift(table, 0.004)
    res = []
    for scale in (0.5, 1.0, 2.0):
        m = dataclasses.replace(model, sign_width=fj.SIGN_WIDTH * scale)
        tr = fj.simulate(m, 0.63, tb, t1=20.0, fs=200.0)
        res.append(fj.oscillation(tr))
    for r in (res[0], res[2]):
        assert r["frequency_Hz"] == pytest.approx(res[1]["frequency_Hz"], rel=1e-4)
        assert r["amplitude_m"] == pytest.approx(res[1]["amplitude_m"], rel=1e-4)
    # With F_L(U, 0) = 0 the width does not enter at all.
    interp = table.interpolator()
    a = table.signed(0.63, 1e-5, interp, width=1e-3)[1]
    b = table.signed(0.63, 1e-5, interp, width=1e-6)[1]
    assert float(a) == float(b)
