"""Periodic orbits by shooting: Newton on the state at a phase section and the period.

For an autonomous $\\dot y = f(y)$ the time is rescaled to $s = t/T \\in [0, 1]$,
$y' = T f(y)$, and integrated with a fixed number of steps of a diffrax solver (`lax.scan`
over `solver.step`, so the map $\\varphi(y_0, T)$ is smooth in $(y_0, T)$, its shapes are
static, and both forward and reverse autodiff go through it). The unknowns $(y_0, T)$ solve

$$\\varphi(y_0, T) - y_0 = 0,\\qquad c\\cdot y_0 = 0,$$

the second being the phase section (for the harvester $c\\cdot y$ is the tip velocity, so
phase 0 is an extremum of the tip displacement). Newton's method ([`newton`][]) takes its
Jacobian by forward mode and never throws: the result code is kept. The Floquet multipliers
are the eigenvalues of the monodromy matrix $\\partial\\varphi/\\partial y_0$, the state
block of Newton's last Jacobian plus the identity; one of them is 1 (the flow direction).
Gradients of the orbit with respect to `args` follow from the implicit function theorem (one
Newton step with the Jacobian held fixed): no differentiation through the
iterations. (A hand-written loop rather than `optimistix.root_find`: it traces and compiles
about 5x faster and runs 3-8x faster on the harvester.)
"""

from __future__ import annotations

# No `import diffrax` here but in the functions that trace with it: a process that loads
# stored programs (a warm CLI call) never needs it (README, compilation: start-up).
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._defaults import OLD_ORDER, table_in_order
from ._model import observe, vector_field
from ._simulate import simulate

__all__ = [
    "Orbit",
    "flow_map",
    "periodic_orbit",
    "harvester_orbit",
    "floquet_multipliers",
    "stability_count",
    "half_peak_to_peak",
]


class Orbit(eqx.Module):
    """A periodic orbit of $\\dot y = f(t, y, args)$ found by [`periodic_orbit`][].

    **Fields:** `y0` state at phase 0 (on the section $c\\cdot y = 0$); `T` period (s);
    `ys` the orbit at the `n_steps + 1` phases $s_k = k/n$ (`ys[0] = y0`, `ys[-1]` ≈ `y0`);
    `multipliers` the Floquet multipliers (complex, sorted by decreasing modulus);
    `result` Newton's result code (0 converged, 1 iteration cap, 2 non-finite step;
    `NEWTON_RESULTS`); `residual` $|\\varphi(y_0,T)-y_0|_\\infty$.
    """

    y0: jnp.ndarray
    T: jnp.ndarray
    ys: jnp.ndarray
    multipliers: jnp.ndarray
    result: jnp.ndarray
    residual: jnp.ndarray
    out: dict | None = None

    @property
    def converged(self):
        return self.result == 0

    @property
    def phases(self):
        """$s_k = t_k/T$ of the samples `ys`."""
        return jnp.linspace(0.0, 1.0, self.ys.shape[-2])

    @property
    def stable(self):
        """True when every multiplier but the trivial one lies inside the unit circle."""
        return stability_count(self.multipliers) == 0

    # The harvester's outputs (filled by `harvester_orbit`: `out` holds the sampled
    # `observe` outputs at the phases `s_k`).
    @property
    def amplitude_m(self):
        """Amplitude (m) of the tip's fundamental, `harmonics_m(1)[0]`: what
        [`feh_jax.oscillation`][], a sweep and a calibration call `amplitude_m`."""
        return self.harmonics_m(1)[0]

    @property
    def half_peak_to_peak_m(self):
        """Half the tip's peak to peak (m), from the spectrally interpolated orbit."""
        return half_peak_to_peak(self.out["w"])

    @property
    def frequency_Hz(self):
        """1/T (Hz)."""
        return 1.0 / self.T

    def harmonics_m(self, n: int = 5):
        """Amplitudes (m) of the first `n` harmonics of the tip displacement."""
        w = self.out["w"][:-1]
        return 2.0 * jnp.abs(jnp.fft.rfft(w)[1 : n + 1]) / w.shape[0]

    def mean(self, key: str):
        """Mean over one period of a sampled output, e.g. `mean("P_f_to_VI")` (W)."""
        return jnp.mean(self.out[key][:-1])

    @property
    def max_abs_alpha_r(self):
        """max |alpha_r| over the orbit (rad)."""
        return jnp.max(jnp.abs(self.out["alpha_r"]))


def half_peak_to_peak(w, refine: int = 16):
    """Half peak to peak of one sampled period `w` (`w[-1]` = `w[0]`), from the trigonometric
    interpolant on a `refine`-times finer grid: spectrally accurate for a smooth orbit, where
    the raw samples are only second-order accurate at the extrema."""
    x = w[:-1]
    n = x.shape[0]
    X = jnp.fft.rfft(x)
    fine = jnp.fft.irfft(X, n * refine) * refine
    return 0.5 * (jnp.max(fine) - jnp.min(fine))


def stability_count(multipliers):
    """Number of Floquet multipliers outside the unit circle, the trivial one (closest to
    +1) excluded: 0 means an orbitally stable cycle."""
    mu = jnp.asarray(multipliers)
    trivial = jnp.argmin(jnp.abs(mu - 1.0))
    outside = (jnp.abs(mu) > 1.0) & (jnp.arange(mu.shape[-1]) != trivial)
    return jnp.sum(outside)


def flow_map(f, y0, T, args, n_steps: int, solver=None):
    """$\\varphi(y_0, T)$: `n_steps` fixed steps of `solver` over one period in rescaled time.

    **Arguments:** `f(t, y, args)` the vector field (t in s); `y0` the initial state; `T`
    the period (s); `n_steps` (static) steps per period; `solver` a diffrax solver
    (`Tsit5()` by default).

    **Returns:** `(y1, ys)`: the state after one period and all `n_steps + 1` states.
    """
    import diffrax

    solver = _differentiable(solver)
    term = diffrax.ODETerm(lambda s, y, a: T * f(T * s, y, a))
    ds = 1.0 / n_steps
    state = solver.init(term, 0.0, ds, y0, args)

    def step(carry, k):
        y, st = carry
        s0 = k * ds
        y1, _, _, st, _ = solver.step(term, s0, s0 + ds, y, args, st, made_jump=False)
        return (y1, st), y1

    (y1, _), ys = jax.lax.scan(step, (y0, state), jnp.arange(n_steps, dtype=float))
    return y1, jnp.concatenate([y0[None], ys])


def _differentiable(solver, kind="bounded"):
    """The solver with its stages in a "bounded" loop: diffrax's default checkpointed stage
    loop has a custom VJP, which forward mode (Newton's Jacobian, the monodromy) cannot go
    through; the bounded loop supports both modes. `kind="lax"` supports forward mode only
    and compiles several times faster (continuation needs no reverse mode)."""
    import diffrax

    solver = diffrax.Tsit5() if solver is None else solver
    if hasattr(solver, "scan_kind") and solver.scan_kind is None:
        solver = eqx.tree_at(lambda s: s.scan_kind, solver, kind, is_leaf=lambda x: x is None)
    return solver


def _shooting_residual(f, c, n_steps, solver):
    def fn(z, args):
        y0, T = z[:-1], z[-1]
        y1, _ = flow_map(f, y0, T, args, n_steps, solver)
        return jnp.concatenate([y1 - y0, (c @ y0)[None]])

    return fn


def floquet_multipliers(f, y0, T, args, n_steps: int, solver=None):
    """Eigenvalues of the monodromy matrix $\\partial\\varphi/\\partial y_0$ (forward mode),
    sorted by decreasing modulus."""
    M = jax.jacfwd(lambda y: flow_map(f, y, T, args, n_steps, solver)[0])(y0)
    mu = jnp.linalg.eigvals(M)
    return mu[jnp.argsort(-jnp.abs(mu))]


def adaptive_multipliers(f, y0, T, args, rtol=1e-12, atol=1e-14):
    """Floquet multipliers from the monodromy of an adaptive Tsit5 solve over one period
    (forward mode, `diffrax.ForwardMode`), independent of the shooting map's fixed step.

    The fixed-step map's Jacobian carries the step's error, which a vector field that is
    only C1 (the harvester's cubic force table) makes O(h^2) and irregular in h; the step
    controller here resolves the knots instead. Use it for a multiplier close to 1."""
    import diffrax

    def phi(y):
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(f),
            diffrax.Tsit5(),
            0.0,
            T,
            None,
            y,
            args=args,
            stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
            adjoint=diffrax.ForwardMode(),
            max_steps=2**16,
        )
        return sol.ys[-1]

    mu = jnp.linalg.eigvals(jax.jacfwd(phi)(y0))
    return mu[jnp.argsort(-jnp.abs(mu))]


NEWTON_RESULTS = ("converged", "max_steps", "nonfinite")


def newton(F, z0, rtol, atol, max_steps):
    """Newton's method on the square system $F(z) = 0$, the Jacobian by forward mode.

    Stops when a step satisfies $|\\Delta z_i| \\le$ `atol` + `rtol` $|z_i|$ for every $i$
    (the iterate after it is returned), after `max_steps` steps, or at a non-finite step.
    Under `vmap` every lane stops when the slowest does, its converged iterate unchanged
    by the extra steps (a converged lane's further steps are below its tolerance).

    **Returns:** `(z, J, steps, result)`: the iterate, $\\partial F/\\partial z$ at the last
    iterate before it (the one that gave the small step), the steps taken, and the
    result code (an index of `NEWTON_RESULTS`: 0 converged).
    """
    z0 = jnp.asarray(z0, dtype=float)
    n = z0.shape[0]

    def body(c):
        z, k, _, _, _ = c
        J, r = jax.jacfwd(lambda z: (F(z),) * 2, has_aux=True)(z)
        dz = jnp.linalg.solve(J, r)
        finite = jnp.all(jnp.isfinite(dz))
        small = jnp.all(jnp.abs(dz) <= atol + rtol * jnp.abs(z))
        return jnp.where(finite, z - dz, z), k + 1, J, small & finite, ~finite

    init = (z0, jnp.asarray(0), jnp.zeros((n, n)), jnp.asarray(False), jnp.asarray(False))
    z, k, J, done, bad = jax.lax.while_loop(
        lambda c: (c[1] < max_steps) & ~c[3] & ~c[4], body, init
    )
    return z, J, k, jnp.where(done, 0, jnp.where(bad, 2, 1))


def _implicit(F_args, z, J, args):
    """`z` with the derivatives of the implicit function theorem: one Newton step
    $z - J^{-1}F(z, \\text{args})$ with $J$ held constant. At a root its value is `z` (to
    the solver's tolerance) and its derivative $-J^{-1}\\partial F/\\partial\\text{args}$, in
    both forward and reverse mode, without differentiating the iterations."""
    z, J = jax.lax.stop_gradient(z), jax.lax.stop_gradient(J)
    return z - jnp.linalg.solve(J, F_args(z, args))


def _no_grad(tree):
    return jax.tree.map(lambda x: jax.lax.stop_gradient(x) if eqx.is_array(x) else x, tree)


def _solve_orbit_impl(f, c, y0, T, args, n_steps, solver, rtol, atol, max_steps, implicit=True):
    fn = _shooting_residual(f, c, n_steps, solver)
    z0 = jnp.concatenate([y0, jnp.asarray(T, dtype=float)[None]])
    fixed = _no_grad(args)
    z, J, _, result = newton(lambda z: fn(z, fixed), _no_grad(z0), rtol, atol, max_steps)
    if implicit:  # the sweep's lanes need no derivatives and skip this step's trace
        z = _implicit(fn, z, J, args)
    yc, Tc = z[:-1], z[-1]
    y1, ys = flow_map(f, yc, Tc, args, n_steps, solver)
    # The monodromy is the Jacobian's state block plus the identity (at the last iterate,
    # within Newton's tolerance of the root): no second pass of forward mode.
    d = y0.shape[0]
    mu = jnp.linalg.eigvals(J[:d, :d] + jnp.eye(d))
    residual = jnp.max(jnp.abs(y1 - yc))
    return Orbit(
        y0=yc,
        T=Tc,
        ys=ys,
        multipliers=mu[jnp.argsort(-jnp.abs(mu))],
        result=result,
        residual=jax.lax.stop_gradient(residual),
    )


_solve_orbit = eqx.filter_jit(_solve_orbit_impl)


def periodic_orbit(
    f,
    y0,
    T,
    args=None,
    *,
    section=None,
    n_steps: int = 128,
    solver=None,
    rtol=1e-10,
    atol=1e-12,
    max_steps: int = 30,
) -> Orbit:
    """A periodic orbit of the autonomous `f(t, y, args)` near the guess `(y0, T)`.

    **Arguments:**

    - `f`: the vector field, a pure function (hashable: it is a static argument of jit).
    - `y0`: guess of the state at phase 0, shape `(d,)`; `T`: guess of the period (s).
    - `args`: the parameters (any pytree); gradients of the result with respect to them
      use the implicit function theorem.
    - `section`: the vector $c$ of the phase condition $c\\cdot y_0 = 0$; by default the
      last component is zero (for $y = (q, \\dot q)$ a turning point of the last velocity).
    - `n_steps`: fixed steps per period (static); `solver`: a diffrax solver (`Tsit5()`).
    - `rtol`, `atol`, `max_steps`: Newton's tolerances on the unknowns and its iteration cap.

    **Returns:** an [`Orbit`][]; `result != 0` flags a failed Newton solve (no exception).
    """
    y0 = jnp.asarray(y0, dtype=float)
    if y0.ndim != 1:
        raise ValueError(f"y0 must be a 1-D state, got shape {y0.shape}")
    if section is None:
        section = np.eye(y0.shape[0])[-1]
    c = jnp.asarray(section, dtype=float)
    if c.shape != y0.shape:
        raise ValueError(f"section must have the shape of y0 {y0.shape}, got {c.shape}")
    if int(n_steps) != n_steps or n_steps < 4:
        raise ValueError(f"n_steps must be an integer >= 4, got {n_steps!r}")
    solver = _differentiable(solver)
    return _solve_orbit(f, c, y0, T, args, int(n_steps), solver, rtol, atol, int(max_steps))


def _harvester_args(model, table, U):
    modal = model.modal()
    return (model, modal, table, table.interpolator(), jnp.asarray(U, dtype=float))


def harvester_section(model):
    """The phase section of the harvester: $c\\cdot y = \\dot w(L)$, the tip velocity (zero
    weight on the voltage state of an electrical block)."""
    n = model.n_modes
    z = jnp.asarray(model.modal().z_tip)
    return jnp.concatenate([jnp.zeros(n), z, jnp.zeros(model.n_state - 2 * n)])


def orbit_guess(model, U, table=None, *, t1=20.0, dt=5e-3, w0=1e-3):
    """A starting guess `(y0, T)` from a fixed-step transient of `t1` s (m/s, s, m): the state
    at the last crossing of the phase section (tip velocity from + to -, a maximum of the
    tip displacement), interpolated linearly between the samples so that it lies on the
    section, and the mean spacing of the last crossings. Host-side; returns NumPy arrays, or
    `None` when no oscillation is seen.

    **Raises:** `TypeError` for the old order `(model, table, U)`.
    """
    table = table_in_order("orbit_guess", model, U, table, old=OLD_ORDER)
    traj = simulate(model, U, table, t1=t1, fs=1.0 / dt, w0=w0, adaptive=False, dt=dt, throw=False)
    w, y = np.asarray(traj.w), np.asarray(traj.y)
    if not np.all(np.isfinite(y)):
        return None
    return seed_from_samples(y, w, np.asarray(harvester_section(model)), dt)


def seed_from_samples(y, w, c, dt):
    """`(y0, T)` from states `y` sampled every `dt` s (section vector `c`, tip displacement
    `w`), over their second half: see [`orbit_guess`][]; `None` without three crossings."""
    half = len(w) // 2
    v = y @ c
    k = np.nonzero((v[:-1] > 0) & (v[1:] <= 0))[0]
    k = k[k >= half]
    if len(k) < 3 or np.ptp(w[half:]) < 1e-9:
        return None
    frac = v[k] / (v[k] - v[k + 1])
    tc = (k + frac) * dt
    j = k[-1]
    return y[j] + frac[-1] * (y[j + 1] - y[j]), float(np.mean(np.diff(tc[-4:])))


def _harvester_orbit_impl(
    model, table, U, y0, T, n_steps, solver, rtol, atol, max_steps, implicit=True
):
    """The harvester's orbit, unjitted: inside a caller's `vmap` a nested jit would be
    batched again at every level, which multiplies the tracing time."""
    args = _harvester_args(model, table, U)
    c = harvester_section(model)
    orb = _solve_orbit_impl(
        vector_field, c, y0, T, args, n_steps, solver, rtol, atol, max_steps, implicit
    )
    ts = orb.phases * orb.T
    out = jax.vmap(lambda t, y: observe(*args, t, y))(ts, orb.ys)
    return eqx.tree_at(lambda o: o.out, orb, out, is_leaf=lambda x: x is None)


_harvester_orbit = eqx.filter_jit(_harvester_orbit_impl)


def harvester_orbit(
    model,
    U,
    table=None,
    *,
    y0=None,
    T=None,
    n_steps: int = 128,
    solver=None,
    rtol=1e-10,
    atol=1e-12,
    max_steps: int = 30,
) -> Orbit:
    """The harvester's limit cycle at flow speed `U` (m/s), by [`periodic_orbit`][] on
    [`feh_jax.vector_field`][] with the section "tip velocity zero".

    **Arguments:** `model` the [`Harvester`][]; `U` (m/s); `table` the [`ForceTable`][]
    (default: the embedded one);
    `y0`, `T` the guess (state, period s; by default from a 20-s transient, see
    [`orbit_guess`][]); `n_steps`, `solver`, `rtol`, `atol`, `max_steps` as in
    [`periodic_orbit`][].

    **Returns:** an [`Orbit`][] with `out` filled: `amplitude_m` (the fundamental),
    `half_peak_to_peak_m`, `frequency_Hz`,
    `harmonics_m()`, `mean("P_f_to_VI")`, `multipliers`, `stable`, `converged`. Gradients
    with respect to `model`, `table` and `U` use the implicit function theorem.
    """
    table = table_in_order("harvester_orbit", model, U, table)
    if y0 is None or T is None:
        g = orbit_guess(model, float(U), table)
        if g is None:
            raise ValueError(f"no oscillation to start from at U = {float(U)} m/s; give y0 and T")
        y0 = g[0] if y0 is None else y0
        T = g[1] if T is None else T
    y0 = jnp.asarray(y0, dtype=float)
    if y0.shape != (model.n_state,):
        raise ValueError(f"y0 must have shape ({model.n_state},), got {y0.shape}")
    solver = _differentiable(solver)
    return _harvester_orbit(
        model,
        table,
        U,
        y0,
        jnp.asarray(T, dtype=float),
        int(n_steps),
        solver,
        rtol,
        atol,
        int(max_steps),
    )
