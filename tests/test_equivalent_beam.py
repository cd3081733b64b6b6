"""Appendix A: Table A1, the constraints, the Lagrange conditions and differentiability."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import feh_jax as fj


def test_table_A1():
    beam, info = fj.equivalent_beam()
    assert float(beam.E) == pytest.approx(234e9, rel=5e-3)
    assert float(beam.rho) == pytest.approx(7171, rel=5e-3)
    assert float(beam.h) == pytest.approx(0.316e-3, rel=5e-3)
    assert float(info["kkt_residual"]) < 1e-12


def test_constraints_A2_A3_hold_exactly():
    p = fj.EquivalentBeamProblem()
    beam, _ = fj.equivalent_beam(p)
    lam = fj.cantilever_roots(1)[0]
    a = np.sqrt(float(beam.E) * float(beam.h) ** 2 / (12 * float(beam.rho)))
    assert a * (lam / 0.108) ** 2 == pytest.approx(157.0, rel=1e-12)
    w = 0.565 * 0.108**3 / (3 * float(beam.E) * 0.05 * float(beam.h) ** 3 / 12)
    assert w == pytest.approx(7.7e-3, rel=1e-12)


def test_lagrange_conditions_of_A4():
    """grad Obj lies in the span of the gradients of the paper's raw constraints (Eq. A4)."""
    p = fj.EquivalentBeamProblem()
    beam, _ = fj.equivalent_beam(p)
    x = jnp.array([beam.E / p.E0, beam.rho / p.rho0, beam.h / p.h0])
    lam1 = fj.cantilever_roots(1)[0]

    def raw(x):
        b = p.beam(x)
        return jnp.stack(
            [p.omega_exp - b.a * (lam1 / p.L) ** 2, p.w_exp - b.static_tip_deflection(p.p_L)]
        )

    g = jax.grad(p.objective)(x)
    C = jax.jacobian(raw)(x)
    mult, *_ = np.linalg.lstsq(np.asarray(C.T), -np.asarray(g), rcond=None)
    np.testing.assert_allclose(np.asarray(C.T) @ mult, -np.asarray(g), atol=1e-10)
    # And the solution is a minimum on the feasible set, not just a stationary point:
    # moving along the constraint manifold's tangent increases Obj.
    null = np.linalg.svd(np.asarray(C))[2][-1]
    for s in (1e-3, -1e-3):
        y = x + s * null
        # Project back onto the constraints with a few Newton steps.
        for _ in range(20):
            r = raw(y)
            Jc = jax.jacobian(raw)(y)
            y = y - Jc.T @ jnp.linalg.solve(Jc @ Jc.T, r)
        assert float(p.objective(y)) > float(p.objective(x))


def test_differentiable_against_finite_differences():
    def E_of(omega):
        beam, _ = fj.equivalent_beam(fj.EquivalentBeamProblem(omega_exp=omega))
        return beam.E

    g = jax.grad(E_of)(157.0)
    h = 1e-3
    fd = (E_of(157.0 + h) - E_of(157.0 - h)) / (2 * h)
    assert float(g) == pytest.approx(float(fd), rel=1e-6)


def test_beam_width_inferred_from_table_A1():
    b, misfit = fj.infer_beam_width()
    assert float(b) == pytest.approx(0.050, rel=5e-3)
    assert float(misfit) < 2e-3


def test_beam_width_gradient_against_finite_differences():
    """db/dh_target through the implicit adjoints of both root finds (nested)."""
    b_of = lambda h: fj.infer_beam_width(target_h=h)[0]
    g = jax.grad(b_of)(0.316e-3)
    d = 1e-9
    fd = (b_of(0.316e-3 + d) - b_of(0.316e-3 - d)) / (2 * d)
    assert float(g) == pytest.approx(float(fd), rel=1e-4)
