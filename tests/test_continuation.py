"""Pseudo-arclength continuation (`feh_jax._continuation`): the subcritical normal form's
fold, and Parkinson-Smith galloping hysteresis against Krylov-Bogoliubov averaging."""

import diffrax
import jax.numpy as jnp
import numpy as np
import pytest

import feh_jax as fj

# Parkinson & Smith (1964), square prism: C_Fy = A1 t - A3 t^3 + A5 t^5 - A7 t^7, t = tan(alpha).
PS = (2.69, 168.0, 6270.0, 59900.0)


def subcritical(t, y, a):
    mu, (om, b) = a
    x, v = y
    r2 = x * x + v * v
    g = mu + r2 - r2 * r2
    h = om + b * r2
    return jnp.array([g * x - h * v, h * x + g * v])


def parkinson_smith(t, y, a):
    """Y'' + 2 zeta Y' + Y = n U^2 C_Fy(Y'/U) in the time omega t and length D."""
    U, (n, zeta) = a
    Y, V = y
    s = V / U
    A1, A3, A5, A7 = PS
    C = A1 * s - A3 * s**3 + A5 * s**5 - A7 * s**7
    return jnp.array([V, -Y - 2 * zeta * V + n * U**2 * C])


def _subcritical_branch(hopf):
    return fj.continuation(
        subcritical,
        jnp.zeros(2),
        None,
        0.0,
        p_range=(-0.5, 0.2),
        base=(1.0, 0.3),
        hopf=hopf,
        n_steps=48,
        ds=0.1,
        y_scale=1.0,
    )


def test_subcritical_fold_and_stability():
    br = _subcritical_branch((np.array([1, -1j]) / np.sqrt(2), 1.0, 0.05))
    folds = br.of_type("fold")
    assert len(folds) == 1
    assert folds[0]["p"] == pytest.approx(-0.25, abs=1e-7)
    assert folds[0]["amplitude"] == pytest.approx(np.sqrt(0.5), rel=1e-5)
    # Inner cycle (below the fold amplitude) unstable, outer stable.
    inner = br.amplitude < np.sqrt(0.5) - 0.02
    outer = br.amplitude > np.sqrt(0.5) + 0.02
    assert inner.any() and outer.any()
    assert not br.stable[inner].any() and br.stable[outer].all()
    # Every point lies on r^4 - r^2 - mu = 0.
    r2 = br.amplitude**2
    np.testing.assert_allclose(br.p + r2 - r2**2, 0.0, atol=1e-6)


def kb_folds(A):
    """Folds of the averaged amplitude equation in u = U/U_onset (Krylov-Bogoliubov):
    A1/(2u) = g(x), g = A1/2 - 3A3/8 x + 5A5/16 x^2 - 35A7/128 x^3, x = (a/U)^2."""
    A1, A3, A5, A7 = A
    g = np.polynomial.Polynomial([A1 / 2, -3 * A3 / 8, 5 * A5 / 16, -35 * A7 / 128])
    xs = np.sort(g.deriv().roots().real)
    u = A1 / (2 * g(xs))
    return u, u * np.sqrt(xs)


def _ps_branch(n_mass):
    zeta = n_mass * PS[0] / 2  # onset at U = 1 (the Hopf point)
    return fj.continuation(
        parkinson_smith,
        jnp.zeros(2),
        None,
        1.0,
        p_range=(0.9, 2.4),
        base=(n_mass, zeta),
        hopf=(np.array([1, 1j]) / np.sqrt(2), 1.0, 0.02),
        n_steps=64,
        ds=0.05,
        y_scale=0.3,
        max_points=120,
    )


def test_parkinson_smith_folds_match_averaging():
    """Both folds of the hysteresis loop within 1 % of the averaged equation (n = 4.3e-4)."""
    br = _ps_branch(4.3e-4)
    folds = br.of_type("fold")
    assert len(folds) == 2, br.bifurcations
    u_kb, a_kb = kb_folds(PS)
    # Continuation meets the upper-speed fold (small x) first.
    got = np.array([[f["p"], f["amplitude"]] for f in folds])
    order = np.argsort(got[:, 0])
    kb = np.c_[u_kb, a_kb][np.argsort(u_kb)]
    np.testing.assert_allclose(got[order], kb, rtol=1e-2)
    # Stable lower and upper branches, unstable between the folds.
    i1, i2 = folds[0]["index"], folds[1]["index"]
    assert br.stable[2 : i1 - 1].all()
    assert not br.stable[i1 + 2 : i2 - 1].any()
    assert br.stable[i2 + 2 :].all()
    assert br.p[-1] > 2.3


def test_parkinson_smith_stable_branches_match_transients():
    """At u = 1.5 a transient from below the lower cycle and one from above the upper cycle
    settle on the two stable cycles of the branch."""
    n_mass = 4.3e-4
    zeta = n_mass * PS[0] / 2
    br = _ps_branch(n_mass)
    u = 1.5
    amps = []
    for k in range(len(br.p) - 1):
        if (br.p[k] - u) * (br.p[k + 1] - u) <= 0 and br.stable[k] and br.stable[k + 1]:
            # The branch's neighbour seeds the orbit at exactly u.
            o = fj.periodic_orbit(
                parkinson_smith, br.y0[k], br.T[k], (u, (n_mass, zeta)), n_steps=64
            )
            assert int(o.result) == 0 and bool(o.stable)
            amps.append(float(fj.half_peak_to_peak(o.ys[:, 0])))
    assert len(amps) == 2
    lo, hi = sorted(amps)
    for a0, target in ((0.5 * lo, lo), (1.2 * hi, hi)):
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(parkinson_smith),
            diffrax.Tsit5(),
            0.0,
            40000.0,
            None,
            jnp.array([a0, 0.0]),
            args=(u, (n_mass, zeta)),
            saveat=diffrax.SaveAt(ts=jnp.linspace(39900.0, 40000.0, 4001)),
            stepsize_controller=diffrax.PIDController(rtol=1e-9, atol=1e-12),
            max_steps=2**20,
        )
        Y = np.asarray(sol.ys[:, 0])
        assert 0.5 * np.ptp(Y) == pytest.approx(target, rel=2e-3)


def rossler(t, u, a):
    c, (aa, b) = a
    x, y, z = u
    return jnp.array([-y - z, x + aa * y, b + z * (x - c)])


def test_rossler_period_doubling():
    """Rossler a = b = 0.2: the period-1 cycle doubles near c = 2.832, the first step of the
    well-known cascade. Started from a transient at c = 2.5; at the refined point a
    multiplier is -1 (a check independent of the literature value)."""
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(rossler),
        diffrax.Tsit5(),
        0.0,
        300.0,
        0.01,
        jnp.array([1.0, 1.0, 0.0]),
        args=(2.5, (0.2, 0.2)),
        saveat=diffrax.SaveAt(ts=jnp.linspace(250, 300, 5001)),
        stepsize_controller=diffrax.PIDController(rtol=1e-9, atol=1e-9),
        max_steps=100_000,
    )
    Y, t = np.asarray(sol.ys), np.linspace(250, 300, 5001)
    up = np.nonzero((Y[:-1, 1] < 0) & (Y[1:, 1] >= 0))[0]
    br = fj.continuation(
        rossler,
        Y[up[-1]],
        t[up[-1]] - t[up[-2]],
        2.5,
        p_range=(2.5, 3.1),
        base=(0.2, 0.2),
        section=[0.0, 1.0, 0.0],
        n_steps=128,
        ds=0.05,
        y_scale=3.0,
    )
    pd = br.of_type("period_doubling")
    assert len(pd) == 1 and not br.of_type("fold") and not br.of_type("torus")
    assert pd[0]["p"] == pytest.approx(2.832, abs=2e-3)
    assert br.stable[0] and not br.stable[-1]
    k = pd[0]["index"]
    o = fj.periodic_orbit(
        rossler, br.y0[k], br.T[k], (pd[0]["p"], (0.2, 0.2)), section=[0.0, 1.0, 0.0], n_steps=128
    )
    mu = np.asarray(o.multipliers)
    assert np.min(np.abs(mu + 1.0)) < 1e-6


def stuart_landau(t, y, a):
    """z' = (mu + i om) z - (1 + i c)|z|^2 z in Cartesian form."""
    mu, (om, c) = a
    x, v = y
    r2 = x * x + v * v
    return jnp.array([mu * x - om * v - r2 * (x - c * v), om * x + mu * v - r2 * (v + c * x)])


def test_hopf_normal_form_stuart_landau():
    """With x = 2 Re(z q), |q| = 1, Stuart-Landau's z_SL = x + iv has |z_SL|^2 = 2|z|^2, so
    its normal form is z' = i om z - 2(1 + ic)|z|^2 z: l1 = Re(c1)/om = -2/om, supercritical;
    the predicted cycle is the exact one, r = sqrt(mu)."""
    from feh_jax._hopf import hopf_cycle, hopf_normal_form

    for om, c in ((2.0, 0.5), (3.0, -1.0)):
        nf = hopf_normal_form(stuart_landau, np.zeros(2), 0.0, base=(om, c))
        assert nf["omega"] == pytest.approx(om, rel=1e-12)
        assert nf["l1"] == pytest.approx(-2 / om, rel=1e-9)
        assert nf["dsigma_dp"] == pytest.approx(1.0, rel=1e-8)
        assert nf["criticality"] == "supercritical"
        assert hopf_cycle(nf, np.zeros(2), -0.01) is None
        y0, T, _ = hopf_cycle(nf, np.zeros(2), 0.01)
        assert np.hypot(*y0) == pytest.approx(0.1, rel=1e-8) and T == pytest.approx(2 * np.pi / om)
        o = fj.periodic_orbit(stuart_landau, y0, T, (0.01, (om, c)), n_steps=64)
        assert int(o.result) == 0 and float(o.T) == pytest.approx(2 * np.pi / (om - 0.01 * c))


def test_hopf_normal_form_subcritical():
    """r' = mu r + r^3 - r^5: l1 = 2/om > 0, subcritical; the cycle lies at mu < 0 with
    r^2 = (1 - sqrt(1 + 4 mu))/2 = -mu + O(mu^2), and Newton from the prediction finds it."""
    from feh_jax._hopf import hopf_cycle, hopf_normal_form

    om, b = 1.5, 0.3
    nf = hopf_normal_form(subcritical, np.zeros(2), 0.0, base=(om, b))
    assert nf["l1"] == pytest.approx(2 / om, rel=1e-9) and nf["criticality"] == "subcritical"
    assert hopf_cycle(nf, np.zeros(2), 0.01) is None
    mu = -0.01
    y0, T, _ = hopf_cycle(nf, np.zeros(2), mu)
    r2 = (1 - np.sqrt(1 + 4 * mu)) / 2
    assert abs(float(y0 @ y0) - r2) < 2 * mu**2
    o = fj.periodic_orbit(subcritical, y0, T, (mu, (om, b)), n_steps=64, solver=diffrax.Dopri8())
    assert int(o.result) == 0 and not bool(o.stable)
    assert float(jnp.hypot(*o.y0)) ** 2 == pytest.approx(r2, rel=1e-9)


def two_oscillators(t, y, a):
    """A Stuart-Landau cycle z1 (r = 1, frequency om1) beside a second oscillator z2 with
    growth p: the cycle z2 = 0 has the multipliers exp(-2T) and exp((p +- i om2) T), T =
    2 pi/om1, a complex pair crossing the unit circle at p = 0 (a torus bifurcation)."""
    p, (om1, om2) = a
    x1, v1, x2, v2 = y
    r1, r2 = x1 * x1 + v1 * v1, x2 * x2 + v2 * v2
    return jnp.array(
        [
            (1 - r1) * x1 - om1 * v1,
            om1 * x1 + (1 - r1) * v1,
            (p - r2) * x2 - om2 * v2,
            om2 * x2 + (p - r2) * v2,
        ]
    )


def test_torus_bifurcation_of_two_oscillators():
    """Continuation in p finds exactly one torus point, at p = 0, stable before it."""
    om1, om2 = 1.0, 0.7
    T = 2 * np.pi / om1
    br = fj.continuation(
        two_oscillators,
        [1.0, 0.0, 0.0, 0.0],
        T,
        -0.1,
        p_range=(-0.1, 0.1),
        base=(om1, om2),
        section=[0.0, 1.0, 0.0, 0.0],
        n_steps=64,
        solver=diffrax.Dopri8(),
        ds=0.1,
        y_scale=1.0,
    )
    assert br.status == "left_range"
    tor = br.of_type("torus")
    assert len(tor) == 1 and not br.of_type("fold") and not br.of_type("period_doubling")
    assert abs(tor[0]["p"]) < 1e-8
    i = tor[0]["index"]
    assert br.stable[i] and not br.stable[i + 1]
    # Past the crossing the pair is exp((p +- i om2) T).
    mu, want = br.multipliers[i + 1], np.exp((br.p[i + 1] + 1j * om2) * T)
    np.testing.assert_allclose(
        np.sort_complex(mu[np.abs(mu.imag) > 0.1]),
        np.sort_complex([want, np.conj(want)]),
        rtol=1e-8,
    )


def test_subcritical_fold_from_the_normal_form_predictor():
    """Started from the normal form (l1 > 0: the cycle lies at mu < 0), the branch runs back
    to the fold at mu = -1/4 and turns onto the stable outer cycle."""
    nf = fj.hopf_normal_form(subcritical, np.zeros(2), 0.0, base=(1.0, 0.3))
    br = _subcritical_branch(dict(nf, dp=0.01))
    assert br.p[0] == pytest.approx(-0.01) and not br.stable[0]
    folds = br.of_type("fold")
    assert len(folds) == 1 and folds[0]["p"] == pytest.approx(-0.25, abs=1e-7)
    r2 = br.amplitude**2
    np.testing.assert_allclose(br.p + r2 - r2**2, 0.0, atol=1e-6)
