"""The equivalent homogeneous beam of the piezo composite (Appendix A, Eqs. A1-A4).

The constrained minimisation of Eq. A1 under Eqs. A2 and A3 is solved by Newton's method on
the stationarity conditions of the Lagrangian (Eq. A4), `optimistix.root_find` with
`optx.Newton`, so the result is differentiable with respect to every measured input through
the implicit function theorem (`optx.ImplicitAdjoint`), not through the iterations.

The two constraints are written in logarithmic, dimensionless form,
$\\log(\\omega_{10}/\\omega_{exp}) = 0$ and $\\log(w_L/w_{exp}) = 0$. They describe the same
feasible set as Eqs. A2 and A3, so the stationary point $(E, \\rho, h)$ is the paper's; only
the multipliers are rescaled. In these variables both constraints are linear in
$(\\log E, \\log\\rho, \\log h)$, which makes Newton converge in a few steps.
"""

from __future__ import annotations

# No `import optimistix` here but in the functions that trace with it: a process that loads
# stored programs (a warm CLI call) never needs it (README, compilation: start-up).
import equinox as eqx
import jax
import jax.numpy as jnp

from ._beam import Beam, _as_float, cantilever_roots

__all__ = ["EquivalentBeamProblem", "equivalent_beam", "infer_beam_width"]


class EquivalentBeamProblem(eqx.Module):
    """Measured data of Appendix A (defaults: the paper's values, Table A1 steel layer).

    **Fields** (SI):

    - `L`: cantilever length (m), 0.108.
    - `b`: width (m); not printed in the paper, see [`infer_beam_width`][].
    - `omega_exp`: measured first natural angular frequency (rad/s), 157.
    - `p_L`: static tip load (N), 0.565.
    - `w_exp`: measured static tip deflection (m), 7.7e-3.
    - `E0`, `rho0`, `h0`: steel support layer (Pa, kg/m^3, m): 208e9, 7860, 0.25e-3.
    """

    L: jnp.ndarray = eqx.field(converter=_as_float, default=0.108)
    b: jnp.ndarray = eqx.field(converter=_as_float, default=0.05)
    omega_exp: jnp.ndarray = eqx.field(converter=_as_float, default=157.0)
    p_L: jnp.ndarray = eqx.field(converter=_as_float, default=0.565)
    w_exp: jnp.ndarray = eqx.field(converter=_as_float, default=7.7e-3)
    E0: jnp.ndarray = eqx.field(converter=_as_float, default=208e9)
    rho0: jnp.ndarray = eqx.field(converter=_as_float, default=7860.0)
    h0: jnp.ndarray = eqx.field(converter=_as_float, default=0.25e-3)

    def beam(self, x):
        """The beam for scaled unknowns `x = (E/E0, rho/rho0, h/h0)`."""
        return Beam(L=self.L, b=self.b, h=x[2] * self.h0, E=x[0] * self.E0, rho=x[1] * self.rho0)

    def objective(self, x):
        """Eq. A1, $Obj = \\sum ((q - q_0)/q_0)^2$ over $q = E, \\rho, h$."""
        return jnp.sum((x - 1.0) ** 2)

    def constraints(self, x):
        """Eqs. A2 and A3 as $[\\log(\\omega_{10}/\\omega_{exp}), \\log(w_L/w_{exp})]$."""
        beam = self.beam(x)
        lam1 = cantilever_roots(1)[0]
        omega10 = beam.a * (lam1 / self.L) ** 2
        return jnp.stack(
            [
                jnp.log(omega10 / self.omega_exp),
                jnp.log(beam.static_tip_deflection(self.p_L) / self.w_exp),
            ]
        )

    def lagrangian(self, z):
        """Eq. A4 with `z = (x, lambda_1, lambda_2)`."""
        x, lam = z[:3], z[3:]
        return self.objective(x) + jnp.dot(lam, self.constraints(x))


def _kkt(z, problem):
    """$\\nabla\\Lambda(z)$, zero at the stationary point of Eq. A4."""
    return jax.grad(problem.lagrangian)(z)


def equivalent_beam(problem: EquivalentBeamProblem | None = None, iters: int = 32):
    """Solve Appendix A: the stationary point of the Lagrangian of Eq. A4.

    **Arguments:**

    - `problem`: an [`EquivalentBeamProblem`][].
    - `iters`: the most Newton iterations (quadratic convergence: about 6 reach rounding);
      more raise an error (`throw=True`): the result is never an unconverged point.

    **Returns:** `(beam, info)`: the equivalent [`Beam`][] and a dict with the multipliers
    `lambda`, the residual norm `kkt_residual` of $\\nabla\\Lambda = 0$ and the Newton
    `steps` taken.
    """
    import optimistix as optx

    problem = EquivalentBeamProblem() if problem is None else problem
    z0 = jnp.array([1.0, 1.0, 1.0, 0.0, 0.0])
    sol = optx.root_find(
        _kkt, optx.Newton(rtol=1e-13, atol=1e-14), z0, args=problem, max_steps=iters
    )
    z = sol.value
    info = {
        "lambda": z[3:],
        "kkt_residual": jnp.linalg.norm(_kkt(z, problem)),
        "steps": sol.stats["num_steps"],
    }
    return problem.beam(z[:3]), info


def infer_beam_width(target_E=234e9, target_rho=7171.0, target_h=0.316e-3, problem=None, iters=32):
    """Infer the beam width $b$ that the paper does not print, from Table A1 itself.

    Eq. A2 does not depend on $b$ ($a^2 = Eh^2/(12\\rho)$) but Eq. A3 does, so each $b$ gives
    one equivalent beam. This returns the $b$ whose Appendix A solution is closest, in relative
    least squares, to the printed Table A1 values, by Newton's method on that misfit with
    exact JAX derivatives: `optx.root_find` of the misfit's derivative in $\\log b$, whose
    own derivative goes through the implicit adjoint of [`equivalent_beam`][].

    **Arguments:** the Table A1 equivalent values (Pa, kg/m^3, m) and the other inputs.

    **Returns:** `(b, misfit)`: width (m) and the RMS relative misfit to Table A1.
    """
    import optimistix as optx

    problem = EquivalentBeamProblem() if problem is None else problem
    target = jnp.array([target_E, target_rho, target_h])

    def misfit(log_b):
        beam, _ = equivalent_beam(eqx.tree_at(lambda p: p.b, problem, jnp.exp(log_b)))
        got = jnp.stack([beam.E, beam.rho, beam.h])
        return jnp.mean((got / target - 1.0) ** 2)

    sol = optx.root_find(
        lambda lb, _: jax.grad(misfit)(lb),
        optx.Newton(rtol=1e-10, atol=1e-12),
        jnp.log(problem.b),
        max_steps=iters,
    )
    return jnp.exp(sol.value), jnp.sqrt(misfit(sol.value))
