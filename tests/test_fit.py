"""The shared fitting pieces on problems with known answers."""

import numpy as np
import pytest

import feh_jax as fj
from feh_jax._coordinates import chart_kind
from feh_jax._fit import StopRule, gauss_newton_cov, levenberg_marquardt, resolve_free


def test_covariance_of_a_straight_line_fit():
    """y = a x + b with white noise sigma: the covariance is sigma^2 (X^T X)^-1, and the
    standard deviation of a is sigma / sqrt(sum (x - mean x)^2) (textbook closed form)."""
    x = np.linspace(0.0, 1.0, 21)
    sigma = 0.1
    X = np.stack([x, np.ones_like(x)], axis=1)
    cov, std = gauss_newton_cov(X / sigma, np.eye(2))
    assert np.allclose(cov, sigma**2 * np.linalg.inv(X.T @ X))
    assert std[0] == pytest.approx(sigma / np.sqrt(np.sum((x - x.mean()) ** 2)))
    # Mapped to c = 2a + b by its Jacobian D = [2, 1]: var(c) = D cov D^T.
    _, s_c = gauss_newton_cov(X / sigma, np.array([[2.0, 1.0]]))
    assert s_c[0] ** 2 == pytest.approx(np.array([2.0, 1.0]) @ cov @ np.array([2.0, 1.0]))
    # A fit worse than the scatter (reduced chi^2 = 4) doubles the deviations; a better one
    # never shrinks them.
    assert gauss_newton_cov(X / sigma, np.eye(2), 4.0 * 19, 19)[1] == pytest.approx(2 * std)
    assert gauss_newton_cov(X / sigma, np.eye(2), 0.5 * 19, 19)[1] == pytest.approx(std)


def test_charts_and_free_parameters(model):
    assert chart_kind(model, "vi.m", 3.8e-3) == "log"
    assert chart_kind(model, "vi.m", 0.0) == "signed"  # no log chart from a zero start
    assert chart_kind(model, "effects.fluid_beam_position.beta", 3.11) == "softening"
    assert resolve_free(model, ["gamma", "vi.m"]) == ["effects.fluid_beam_velocity.gamma", "vi.m"]
    with pytest.raises(ValueError, match="twice"):
        resolve_free(model, ["gamma", "effects.fluid_beam_velocity.gamma"])
    with pytest.raises(ValueError, match="cannot calibrate 'nu'"):
        resolve_free(model, ["nu"])
    with pytest.raises(TypeError):
        resolve_free(model, [3])
    with pytest.raises(ValueError, match="transform"):
        fj.Coefficient(transform="cubic")


def _rosenbrock(theta):
    """Rosenbrock as least squares, r = (10 (y - x^2), 1 - x): minimum 0 at (1, 1)."""
    x, y = theta[:, 0], theta[:, 1]
    r = np.stack([10 * (y - x**2), 1 - x], axis=1)
    J = np.stack(
        [np.stack([-20 * x, 10 * np.ones_like(x)], 1), np.stack([-np.ones_like(x), 0 * x], 1)], 1
    )
    return r, J, (theta.copy(),)


def test_levenberg_marquardt_on_known_minima():
    """A batch of lanes: Rosenbrock from two starts (minimum (1, 1)); the same with only y
    free (x held at 0.5: minimum y = 0.25, chi2 = 0.25); an idle lane with nothing free."""
    E_both = np.eye(2)
    E_y = np.array([[0.0, 0.0], [1.0, 0.0]])  # the second free column unused
    E = np.stack([E_both, E_both, E_y, np.zeros((2, 2))])
    th0 = np.array([[-1.2, 1.0], [2.0, 2.0], [0.5, 3.0], [0.3, 0.3]])

    def evaluate(th):
        r, J, aux = _rosenbrock(th)
        return r, np.einsum("knp,kpq->knq", J, E), aux

    tight = StopRule(rel_gain=0.0, tol=1e-20, rtol=1e-12, atol=1e-12)
    res = levenberg_marquardt(evaluate, th0, E, 200, tight)
    assert np.allclose(res.theta[:2], 1.0, atol=1e-6)
    assert res.stop[0] in ("tol", "step") and res.converged(0)
    assert res.stop[1] in ("tol", "step") and res.converged(1)
    assert res.theta[2] == pytest.approx([0.5, 0.25], abs=1e-9)
    assert res.chi2[2] == pytest.approx(0.25)
    assert res.stop[3] == "no_gradient" and np.all(res.theta[3] == th0[3])
    assert np.all(np.diff(res.history[0]) < 0)  # only improving steps are accepted
    assert np.allclose(res.aux[0], res.theta)  # aux is kept at the accepted points
    # The iteration limit is reported as such, never as convergence.
    short = levenberg_marquardt(evaluate, th0, E, 2, tight)
    assert short.stop[0] == "max_iter" and not short.converged(0)


def test_result_codes_from_public_diffrax_results(model, table):
    """`Trajectory.result` is read from public `diffrax.RESULTS` members: a run cut by
    max_steps reports that outcome (also per lane under vmap), a good one success."""
    import jax
    import jax.numpy as jnp

    from feh_jax._simulate import RESULT_NAMES, result_message

    ts = jnp.linspace(0.0, 5.0, 51)
    run = lambda ms: fj.simulate(model, U=0.63, table=table, ts=ts, max_steps=ms, throw=False)
    assert RESULT_NAMES[int(run(50).result)] == "max_steps_reached"
    assert "max_steps" in result_message(int(run(50).result))
    assert int(run(4096).result) == 0
    codes = jax.vmap(
        lambda U: fj.simulate(model, U=U, table=table, ts=ts, max_steps=50, throw=False).result
    )(jnp.array([0.6, 0.63]))
    assert [RESULT_NAMES[int(c)] for c in codes] == ["max_steps_reached"] * 2
    assert result_message(99).startswith("the solver failed")


def test_converged_means_the_criterion_was_met():
    """A straight-line fit with noise (chi2 stays > 0; the least-squares solution, closed
    form) meets the Gauss-Newton step criterion: converged. A stall (every gain below 90 %
    counts) and the iteration limit stop Rosenbrock short of (1, 1): not converged."""
    x = np.linspace(0.0, 1.0, 21)
    y = 2.0 * x + 0.5 + 0.1 * np.random.default_rng(0).standard_normal(x.size)
    X = np.stack([x, np.ones_like(x)], axis=1)

    def line(th):
        return th @ X.T - y, np.broadcast_to(X, (th.shape[0], *X.shape)), ()

    res = levenberg_marquardt(line, np.zeros((1, 2)), np.eye(2)[None], 50, StopRule())
    assert res.stop[0] == "step" and res.converged(0) and res.message(0).startswith("converged")
    # Within the criterion atol + rtol |x| of the closed-form solution.
    assert res.theta[0] == pytest.approx(np.linalg.lstsq(X, y, rcond=None)[0], abs=3e-6)
    assert res.chi2[0] > 0.05

    E = np.eye(2)[None]
    th0 = np.array([[-1.2, 1.0]])
    stall = levenberg_marquardt(_rosenbrock, th0, E, 200, StopRule(rel_gain=0.9, patience=1))
    assert stall.stop[0] == "stalled" and not stall.converged(0)
    assert stall.message(0).startswith("not converged")
    assert np.max(np.abs(stall.theta[0] - 1.0)) > 1e-3  # short of the minimum
    cut = levenberg_marquardt(_rosenbrock, th0, E, 3, StopRule())
    assert cut.stop[0] == "max_iter" and not cut.converged(0)


def test_one_failure_rule():
    """A failed record (solver status or a non-finite residual) costs FAILED on each compared
    feature and nothing elsewhere; the others are kept as they are."""
    import jax.numpy as jnp

    from feh_jax._fit import FAILED, penalise_failures

    r = jnp.array([[0.1, -0.2, 0.3], [0.1, jnp.nan, 0.0], [0.5, 0.5, 0.5]])
    out, ok = penalise_failures(r, jnp.array([0, 0, 3]), jnp.array([[1, 1, 1], [1, 0, 1], [1] * 3]))
    assert list(np.asarray(ok)) == [True, False, False]
    assert np.allclose(out[0], r[0])
    assert np.allclose(out[1], [FAILED, 0.0, FAILED]) and np.allclose(out[2], FAILED)
