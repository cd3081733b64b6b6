"""Periodic orbits by shooting (`feh_jax._orbit`) against exact orbits, and the harvester's
orbit against a long tight transient."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import feh_jax as fj
from feh_jax._orbit import adaptive_multipliers, floquet_multipliers


def stuart_landau(t, y, a):
    """z' = (mu + i om) z - (1 + i c)|z|^2 z in Cartesian form."""
    mu, om, c = a
    x, v = y
    r2 = x * x + v * v
    return jnp.array([mu * x - om * v - r2 * (x - c * v), om * x + mu * v - r2 * (v + c * x)])


def subcritical(t, y, a):
    """r' = mu r + r^3 - r^5, theta' = om + b r^2 in Cartesian form."""
    mu, om, b = a
    x, v = y
    r2 = x * x + v * v
    g = mu + r2 - r2 * r2
    h = om + b * r2
    return jnp.array([g * x - h * v, h * x + g * v])


def van_der_pol(t, y, mu):
    x, v = y
    return jnp.array([v, mu * (1 - x * x) * v - x])


DOPRI8 = diffrax.Dopri8()
SL = (0.3, 2.0, 0.5)


def test_stuart_landau_exact_orbit():
    mu, om, c = SL
    o = fj.periodic_orbit(stuart_landau, [0.4, 0.0], 3.0, jnp.array(SL), n_steps=64, solver=DOPRI8)
    assert int(o.result) == 0
    T = 2 * np.pi / (om - c * mu)
    assert abs(float(o.T) - T) < 1e-10 * T
    r = np.hypot(*np.asarray(o.ys).T)
    np.testing.assert_allclose(r, np.sqrt(mu), rtol=1e-10)
    mults = np.sort(np.abs(np.asarray(o.multipliers)))
    np.testing.assert_allclose(mults, [np.exp(-2 * mu * T), 1.0], rtol=1e-8)
    assert bool(o.stable) and float(o.y0[1]) == pytest.approx(0.0, abs=1e-14)


def test_stuart_landau_gradients_implicit_function_theorem():
    """dT/d(mu, om, c) by the IFT against the closed form and central differences."""
    mu, om, c = SL

    def period(a):
        return fj.periodic_orbit(stuart_landau, [0.55, 0.0], 3.4, a, n_steps=64, solver=DOPRI8).T

    a = jnp.array(SL)
    g = np.asarray(jax.grad(period)(a))
    d = (om - c * mu) ** 2
    np.testing.assert_allclose(g, 2 * np.pi * np.array([c, -1.0, mu]) / d, rtol=1e-8)
    h = 1e-6
    fd = [(period(a.at[i].add(h)) - period(a.at[i].add(-h))) / (2 * h) for i in range(3)]
    np.testing.assert_allclose(g, np.asarray(fd), rtol=1e-6)


def test_subcritical_normal_form_both_cycles():
    """For -1/4 < mu < 0 the stable outer and unstable inner cycles, r^2 = (1 +- sqrt(1+4mu))/2."""
    mu, om, b = -0.2, 1.0, 0.3
    a = jnp.array([mu, om, b])
    for sign, stable in ((+1, True), (-1, False)):
        r2 = (1 + sign * np.sqrt(1 + 4 * mu)) / 2
        T = 2 * np.pi / (om + b * r2)
        guess = [1.05 * np.sqrt(r2), 0.0]
        o = fj.periodic_orbit(subcritical, guess, 1.02 * T, a, n_steps=96, solver=DOPRI8)
        assert int(o.result) == 0
        np.testing.assert_allclose(float(jnp.hypot(*o.y0)), np.sqrt(r2), rtol=1e-9)
        np.testing.assert_allclose(float(o.T), T, rtol=1e-9)
        lam = mu + 3 * r2 - 5 * r2**2  # d(r')/dr on the cycle
        mults = np.asarray(o.multipliers)
        nontrivial = mults[np.argmax(np.abs(mults - 1.0))]
        np.testing.assert_allclose(nontrivial.real, np.exp(lam * T), rtol=1e-7)
        assert bool(o.stable) is stable


def test_van_der_pol_period():
    """T = 2 pi (1 + mu^2/16 - 5 mu^4/3072 + O(mu^6)) at small mu; T(1) = 6.6632868593."""
    for mu in (0.05, 0.1):
        o = fj.periodic_orbit(van_der_pol, [2.0, 0.0], 6.3, mu, n_steps=64, solver=DOPRI8)
        series = 2 * np.pi * (1 + mu**2 / 16 - 5 * mu**4 / 3072)
        assert abs(float(o.T) - series) < 2 * np.pi * mu**6
        assert abs(float(o.T) - 2 * np.pi * (1 + mu**2 / 16)) > 0.5 * 2 * np.pi * 5 * mu**4 / 3072
    o = fj.periodic_orbit(van_der_pol, [2.0, 0.0], 6.6, 1.0, n_steps=128, solver=DOPRI8)
    assert int(o.result) == 0
    assert float(o.T) == pytest.approx(6.6632868593, abs=2e-10)
    # A stable cycle: the non-trivial multiplier is exp(the integral of the divergence).
    xs = np.asarray(o.ys[:-1, 0])
    div = np.mean(1.0 * (1 - xs**2)) * float(o.T)
    mults = np.asarray(floquet_multipliers(van_der_pol, o.y0, o.T, 1.0, 128, DOPRI8))
    np.testing.assert_allclose(np.prod(mults).real, np.exp(div), rtol=1e-8)
    assert bool(o.stable)


def test_bad_inputs():
    with pytest.raises(ValueError, match="1-D"):
        fj.periodic_orbit(van_der_pol, [[2.0, 0.0]], 6.3, 1.0)
    with pytest.raises(ValueError, match="section"):
        fj.periodic_orbit(van_der_pol, [2.0, 0.0], 6.3, 1.0, section=[1.0])
    with pytest.raises(ValueError, match="n_steps"):
        fj.periodic_orbit(van_der_pol, [2.0, 0.0], 6.3, 1.0, n_steps=2)


def test_newton_failure_is_a_status_not_an_exception():
    # mu < 0: no cycle exists in Stuart-Landau, Newton cannot converge.
    o = fj.periodic_orbit(stuart_landau, [0.4, 0.0], 3.0, jnp.array([-0.3, 2.0, 0.5]), n_steps=16)
    assert int(o.result) != 0 or float(jnp.hypot(*o.y0)) < 1e-6


def _crossing_period(t, w):
    up = np.nonzero((w[:-1] < 0) & (w[1:] >= 0))[0]
    tc = t[up] - w[up] * (t[up + 1] - t[up]) / (w[up + 1] - w[up])
    return (tc[-1] - tc[0]) / (len(tc) - 1)


def test_harvester_orbit_matches_long_tight_transient(model, table):
    """Default model at 0.63 m/s: amplitude and frequency to 1e-6 of a tight transient; the
    trivial multiplier is 1 to 1e-6 (adaptive monodromy)."""
    o = fj.harvester_orbit(model, 0.63, table, n_steps=512)
    assert int(o.result) == 0
    tr = fj.simulate(model, 0.63, table, t1=12.0, fs=4000.0, rtol=1e-12, atol=1e-14)
    t, w = np.asarray(tr.t), np.asarray(tr.w)
    keep = t > 6.0
    T_tr = _crossing_period(t[keep], w[keep])
    assert abs(float(o.frequency_Hz) * T_tr - 1) < 1e-6
    a_tr = 0.5 * (w[keep].max() - w[keep].min())  # 4 kHz samples: peak error ~1e-8
    assert abs(float(o.half_peak_to_peak_m) / a_tr - 1) < 1e-6
    from feh_jax._orbit import _harvester_args

    # The adaptive monodromy's own error is ~1e-6 at rtol 1e-12 and 5e-8 at 1e-14.
    args = _harvester_args(model, table, 0.63)
    mu = adaptive_multipliers(fj.vector_field, o.y0, o.T, args, rtol=1e-14, atol=1e-16)
    assert abs(complex(mu[0]) - 1) < 1e-6
    assert bool(o.stable) and abs(complex(o.multipliers[1])) < 1e-3
    # The power balance over one exact period (Eq. 18): P_f->b = -P_f->VI.
    pfb = float(o.mean("P_fluid_beam_velocity") + o.mean("P_fluid_beam_position"))
    assert abs(pfb + float(o.mean("P_f_to_VI"))) < 1e-3 * abs(pfb)


def test_harvester_orbit_gradients_match_finite_differences(model, table):
    """d(amplitude)/d(U, gamma) by the implicit function theorem against central differences
    of the same discrete orbit (64 steps per period)."""
    o = fj.harvester_orbit(model, 0.63, table, n_steps=64)

    def amp(U, gamma):
        m = model.set("effects.fluid_beam_velocity.gamma", gamma)
        return fj.harvester_orbit(m, U, table, y0=o.y0, T=o.T, n_steps=64).half_peak_to_peak_m

    g = jax.grad(amp, argnums=(0, 1))(0.63, 0.0626)
    h = 1e-6
    fd = (
        (amp(0.63 + h, 0.0626) - amp(0.63 - h, 0.0626)) / (2 * h),
        (amp(0.63, 0.0626 + h) - amp(0.63, 0.0626 - h)) / (2 * h),
    )
    np.testing.assert_allclose(np.asarray(g), np.asarray(fd), rtol=1e-6)
    assert abs(float(g[0])) > 0.1  # the amplitude grows with U: a gradient that can fail


def test_orbit_guess_old_order_is_a_type_error(model, table):
    from feh_jax._orbit import orbit_guess

    with pytest.raises(TypeError, match=r"orbit_guess\(model, U, table\)"):
        orbit_guess(model, table, 0.63)
