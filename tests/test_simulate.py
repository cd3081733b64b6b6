"""Integration: conservation, convergence order, symmetry, gradients, solver status, errors."""

import dataclasses

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import feh_jax as fj


def _energy(modal, y, n):
    A, Ad = y[:, :n], y[:, n:]
    M, K = np.asarray(modal.M), np.asarray(modal.K)
    return 0.5 * np.einsum("ti,ij,tj->t", Ad, M, Ad) + 0.5 * np.einsum("ti,ij,tj->t", A, K, A)


@pytest.mark.parametrize("n", [1, 3])
def test_energy_conserved_without_fluid(model, zero_table, n):
    m = dataclasses.replace(model, effects=(), n_modes=n)
    y0 = jnp.zeros(2 * n).at[0].set(2e-3).at[n].set(0.05)
    if n > 1:
        y0 = y0.at[1].set(-1e-4)
    tr = fj.simulate(m, 0.63, zero_table, t1=5.0, fs=50.0, y0=y0, rtol=1e-11, atol=1e-14)
    E = _energy(m.modal(), np.asarray(tr.y), n)
    assert np.max(np.abs(E / E[0] - 1)) < 1e-8


def test_energy_budget_with_all_forces(model, table):
    """d(KE + PE)/dt equals the sum of the powers of every force (Eqs. 15-19)."""
    tr = fj.simulate(model, 0.63, table, t1=3.0, fs=4000.0, rtol=1e-11, atol=1e-14)
    E = _energy(model.modal(), np.asarray(tr.y), 1)
    P = sum(np.asarray(v) for k, v in tr.out.items() if k.startswith("P_"))
    t = np.asarray(tr.t)
    work = np.concatenate([[0.0], np.cumsum(0.5 * (P[1:] + P[:-1]) * np.diff(t))])
    gross = np.trapezoid(np.abs(P), t)
    assert np.max(np.abs(E - E[0] - work)) < 1e-5 * gross


def _linear_oscillator_case(model, zero_table):
    m = dataclasses.replace(model, effects=(fj.FluidBeamVelocity(gamma=-0.01),))
    md = m.modal()
    k = float(md.K[0, 0] / md.M[0, 0])
    c = 2 * 0.01 * float(md.omega10)
    wd = np.sqrt(k - c**2 / 4)
    A0, V0 = 1e-3, 0.0
    t = np.linspace(0, 1.0, 6)
    B = (V0 + c / 2 * A0) / wd
    exact = np.exp(-c / 2 * t) * (A0 * np.cos(wd * t) + B * np.sin(wd * t))
    return m, t, exact


def test_closed_form_damped_oscillator(model, zero_table):
    """Without VI forces and with the gamma term as damping, A(t) is the closed form."""
    m, t, exact = _linear_oscillator_case(model, zero_table)
    tr = fj.simulate(m, 0.63, zero_table, ts=t, y0=jnp.array([1e-3, 0.0]), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(np.asarray(tr.y[:, 0]), exact, atol=1e-12)


@pytest.mark.parametrize("solver,order", [(diffrax.Tsit5(), 5), (diffrax.Heun(), 2)])
def test_convergence_order(model, zero_table, solver, order):
    """Fixed-step error on a smooth nonlinear problem (Duffing stiffness and linear
    damping, no table) against a tight reference: slope = solver order."""
    m = dataclasses.replace(
        model, effects=(fj.CubicStiffness(k3=3e9), fj.FluidBeamVelocity(gamma=-0.03))
    )
    t = np.linspace(0, 0.5, 6)
    y0 = jnp.array([3e-3, 0.0])
    ref = fj.simulate(m, 0.63, zero_table, ts=t, y0=y0, rtol=1e-13, atol=1e-16)
    dts = np.array([2e-3, 1e-3, 5e-4]) if order == 5 else np.array([1e-3, 5e-4, 2.5e-4])
    errs = []
    for dt in dts:
        tr = fj.simulate(m, 0.63, zero_table, ts=t, y0=y0, adaptive=False, dt=dt, solver=solver)
        errs.append(float(jnp.max(jnp.abs(tr.y[:, 0] - ref.y[:, 0]))))
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert abs(slope - order) < 0.4, (slope, errs)


def test_convergence_full_model(model, table):
    """On the full model the C1 cubic table limits Tsit5 to about third order (measured
    2.7); the fixed-step error still falls fast and is below 1e-8 m at dt = 0.5 ms."""
    ts = np.linspace(0, 2.0, 5)
    ref = fj.simulate(model, 0.63, table, ts=ts, w0=8e-3, rtol=1e-13, atol=1e-15)
    dts = [2e-3, 1e-3, 5e-4]
    errs = [
        float(
            jnp.max(
                jnp.abs(
                    fj.simulate(model, 0.63, table, ts=ts, w0=8e-3, adaptive=False, dt=dt).y - ref.y
                )
            )
        )
        for dt in dts
    ]
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert slope > 2.4 and errs[-1] < 1e-8


def test_mirror_symmetry(model, table):
    """A mirrored initial condition gives the mirrored response: to rounding with fixed
    steps; to the solver tolerance with adaptive steps (a step decision may flip)."""
    for kw, tol in ((dict(adaptive=False, dt=1e-3), 1e-11), ({}, 1e-5)):
        a = fj.simulate(model, 0.63, table, t1=8.0, fs=100.0, w0=1e-3, v0=0.01, **kw)
        b = fj.simulate(model, 0.63, table, t1=8.0, fs=100.0, w0=-1e-3, v0=-0.01, **kw)
        scale = float(jnp.max(jnp.abs(a.w)))
        assert scale > 5e-3  # it did gallop
        assert float(jnp.max(jnp.abs(a.w + b.w))) < tol * scale


def _objective(model, table, params, **kw):
    gamma, beta, FD, FL = params
    m = eqx.tree_at(lambda h: (h.effects[1].gamma, h.effects[2].beta), model, (gamma, beta))
    tb = fj.ForceTable(table.U, table.alpha, FD, FL)
    tr = fj.simulate(m, 0.63, tb, t1=6.0, fs=50.0, **kw)
    return jnp.mean(tr.w[150:] ** 2)


def test_gradients_against_finite_differences(model, table):
    """grad of a late-time scalar wrt gamma, beta and all 50 table entries, against central
    differences of the same fixed-step solver (identical discrete map), and the default
    adaptive solver's gradient against that reference."""
    p0 = (jnp.asarray(0.0626), jnp.asarray(3.11), table.F_D, table.F_L)
    fixed = dict(adaptive=False, dt=1e-3)
    f = jax.jit(lambda p: _objective(model, table, p, **fixed))
    g = jax.jit(jax.grad(lambda p: _objective(model, table, p, **fixed)))(p0)
    rng = np.random.default_rng(0)
    directions = [
        (1.0, 0.0, 0 * table.F_D, 0 * table.F_L),
        (0.0, 1.0, 0 * table.F_D, 0 * table.F_L),
        (0.0, 0.0, jnp.asarray(rng.standard_normal((5, 5))), 0 * table.F_L),
        (0.0, 0.0, 0 * table.F_D, jnp.asarray(rng.standard_normal((5, 5)))),
    ]
    scales = [0.0626, 3.11, 0.01, 0.01]
    for d, s in zip(directions, scales, strict=True):
        # Small steps: the C1 table makes the discrete map only piecewise smooth at the
        # 1e-5 scale, where central differences wander; at 1e-8 they settle on AD.
        h = 1e-8 * s
        plus = jax.tree.map(lambda a, b, h=h: a + h * b, p0, d)
        minus = jax.tree.map(lambda a, b, h=h: a - h * b, p0, d)
        fd = (f(plus) - f(minus)) / (2 * h)
        ad = sum(
            jnp.sum(a * b) for a, b in zip(jax.tree.leaves(g), jax.tree.leaves(d), strict=True)
        )
        assert float(ad) == pytest.approx(float(fd), rel=2e-4), (d, float(ad), float(fd))
    # The default (adaptive, rtol 1e-8) gradient agrees with the reference to 1 %.
    ga = jax.grad(lambda p: _objective(model, table, p))(p0)
    for a, b in zip(jax.tree.leaves(ga)[:2], jax.tree.leaves(g)[:2], strict=True):
        assert float(a) == pytest.approx(float(b), rel=1e-2)
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(ga))


def test_late_time_gradient_with_saveat_ts(model, table):
    """The trap of the brief: the gradient of the *last* saved sample, with max_steps just
    above the steps taken, still matches finite differences."""

    def last(gamma, max_steps):
        m = eqx.tree_at(lambda h: h.effects[1].gamma, model, gamma)
        return fj.simulate(
            m, 0.63, table, t1=4.0, fs=25.0, adaptive=False, dt=2e-3, max_steps=max_steps
        ).w[-1]

    for max_steps in (2001, 2**20):
        ad = jax.grad(last)(0.0626, max_steps)
        h = 1e-7
        fd = (last(0.0626 + h, max_steps) - last(0.0626 - h, max_steps)) / (2 * h)
        assert float(ad) == pytest.approx(float(fd), rel=1e-4)


def test_solver_failure_is_reported_not_raised(model, table):
    tr = fj.simulate(model, 0.63, table, t1=5.0, max_steps=50, throw=False)
    assert int(tr.result) != 0 and not bool(tr.ok)
    with pytest.raises(Exception, match="max"):
        fj.simulate(model, 0.63, table, t1=5.0, max_steps=50)


def test_validity_outputs(model, table):
    tr = fj.simulate(model, 0.63, table, t1=10.0, fs=100.0)
    assert 0 <= float(tr.fraction_outside_table) <= 1
    assert np.rad2deg(float(tr.max_abs_alpha_r)) < 20.0
    strong = fj.ForceTable(table.U, table.alpha, table.F_D, 2.0 * table.F_L)
    tr2 = fj.simulate(model, 0.63, strong, t1=10.0, fs=100.0)
    assert float(tr2.fraction_outside_table) > 0.01  # it left the tabulated range


def test_input_errors(model, table):
    with pytest.raises(Exception, match="U must be > 0"):
        fj.simulate(model, -0.1, table, t1=1.0)
    with pytest.raises(ValueError, match="t1"):
        fj.simulate(model, 0.63, table)
    with pytest.raises(ValueError, match="1-D"):
        fj.simulate(model, 0.63, table, ts=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="y0 must have shape"):
        fj.simulate(model, 0.63, table, t1=1.0, y0=jnp.zeros(3))
    with pytest.raises(ValueError, match="fs > 0"):
        fj.sample_times(1.0, -5.0)


def test_new_values_do_not_recompile(model, table, compiles):
    # 20 speeds, new initial states and a new parameter value: one compilation of the solve.
    # (t1 = 3.3 s at 40 Hz is a size no other test uses, so the first call compiles here.)
    with compiles() as c:
        for k, U in enumerate(np.linspace(0.56, 0.66, 20)):
            m = eqx.tree_at(lambda h: h.effects[2].beta, model, 3.0 + 0.005 * k)
            fj.simulate(
                m,
                float(U),
                table,
                t1=3.3,
                fs=40.0,
                w0=1e-3 * (1 + k / 20),
                dt=1e-2,
                adaptive=False,
                throw=False,
            )
    assert c.count("_solve") == 1
    first = len(c.names)
    with compiles() as c:
        fj.simulate(model, 0.6, table, t1=3.3, fs=40.0, w0=2e-3, dt=9e-3, adaptive=False)
    assert c.count() == 0, c.names
    assert first >= 1


def test_new_length_compiles_once_per_bucket(model, table, compiles):
    # 3.4 s and 3.9 s at 40 Hz (137 and 157 samples) share the 192-sample bucket: the solve
    # compiles at most once; only the tiny cut to the real length is per length.
    with compiles() as c:
        trs = [
            fj.simulate(model, 0.6, table, t1=t1, fs=40.0, dt=1e-2, adaptive=False)
            for t1 in (3.4, 3.9)
        ]
    assert c.count("_solve") <= 1
    assert [tr.t.shape[0] for tr in trs] == [137, 157]
    assert float(trs[0].t[-1]) == pytest.approx(3.4)
    # The padding is invisible: the shared samples agree with the shorter run's.
    np.testing.assert_allclose(trs[1].w[:137], trs[0].w, rtol=0, atol=1e-12)
    assert fj._compile.bucket(137) == fj._compile.bucket(157) == 192


def test_summaries_ignore_padding(model, table):
    # fraction_outside_table is over the real samples only: against a table that the tip
    # leaves, the fraction of a run equals the fraction counted from its own samples.
    strong = fj.ForceTable(table.U, table.alpha, table.F_D, 2.0 * table.F_L)
    tr = fj.simulate(model, 0.63, strong, t1=7.0, fs=50.0, dt=1e-2, adaptive=False)
    out = np.asarray(strong.outside(tr.out["U_r"], tr.out["alpha_r"]))
    assert tr.t.shape[0] == 351
    assert float(tr.fraction_outside_table) == pytest.approx(out.mean(), abs=1e-15)
    assert float(tr.max_abs_alpha_r) == pytest.approx(np.abs(np.asarray(tr.out["alpha_r"])).max())


def test_entry_points_take_model_speed_table(model, table):
    """One argument order (model, U, table); the old order is a TypeError naming it, and
    the table defaults to the embedded one."""
    with pytest.raises(TypeError, match=r"simulate\(model, U, table\)"):
        fj.simulate(model, table, 0.63, t1=1.0)
    with pytest.raises(TypeError, match=r"sweep\(model, U, table\)"):
        fj.sweep(model, table, [0.6])
    with pytest.raises(TypeError, match="model must be a Harvester"):
        fj.simulate(table, 0.63, t1=1.0)
    with pytest.raises(TypeError, match="table must be a ForceTable"):
        fj.simulate(model, 0.63, "table.csv", t1=1.0)
    a = fj.simulate(model, 0.63, t1=1.0, fs=50.0)
    b = fj.simulate(model, 0.63, table, t1=1.0, fs=50.0)
    np.testing.assert_array_equal(np.asarray(a.w), np.asarray(b.w))
