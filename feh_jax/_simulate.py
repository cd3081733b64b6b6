"""Time integration of the modal ODE with diffrax, and the sampled outputs.

Adaptive Tsit5 with a PID controller by default; a fixed step is one argument away. All in
float64 (enabled when `feh_jax` is imported).
"""

from __future__ import annotations

import functools
import os

# No `import diffrax` here but in the functions that trace with it: a process that loads
# stored programs (a warm CLI call) never needs it (README, compilation: start-up).
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._compile import bucket, exported, float_array
from ._defaults import table_in_order
from ._force_table import ForceTable
from ._model import Harvester, observe, vector_field
from ._stability import static_divergence
from ._validity import check_run, warn

__all__ = [
    "Trajectory",
    "simulate",
    "initial_state",
    "sample_times",
    "RESULT_NAMES",
    "result_message",
]

# `Trajectory.result` codes: the index of the solver's outcome in this tuple of public
# `diffrax.RESULTS` members (0 = success), `len(RESULT_NAMES)` for any other outcome.
RESULT_NAMES = (
    "successful",
    "max_steps_reached",
    "dt_min_reached",
    "max_steps_rejected",
    "singular",
    "breakdown",
    "nonlinear_max_steps_reached",
    "nonlinear_divergence",
    "internal_error",
)
_RESULT_TEXT = {
    "successful": "the solve succeeded",
    "max_steps_reached": "the solver reached max_steps before t1 (raise max_steps)",
    "dt_min_reached": "the step size fell below its minimum (a stiff or escaping solution)",
    "max_steps_rejected": "too many rejected steps in a row (a stiff or escaping solution)",
    "singular": "a linear solve met a singular matrix",
    "breakdown": "a linear solve broke down",
    "nonlinear_max_steps_reached": "an implicit step's nonlinear solve did not converge",
    "nonlinear_divergence": "an implicit step's nonlinear solve diverged",
    "internal_error": "diffrax reported an internal error",
}


def _result_code(result):
    """The `RESULT_NAMES` index of a `diffrax.RESULTS` value (traceable; public API only)."""
    import diffrax

    hits = [result == getattr(diffrax.RESULTS, name) for name in RESULT_NAMES]
    return jnp.select(hits, list(range(len(RESULT_NAMES))), default=len(RESULT_NAMES))


def result_message(code: int) -> str:
    """Plain text for a `Trajectory.result` code."""
    code = int(code)
    if 0 <= code < len(RESULT_NAMES):
        return _RESULT_TEXT[RESULT_NAMES[code]]
    return "the solver failed (an outcome outside RESULT_NAMES)"


class Trajectory(eqx.Module):
    """A simulated record, sampled at `t`.

    **Fields:** `t` (s); `y` state `(T, 2N)`; `out`, a dict of sampled outputs of
    [`feh_jax.observe`][] (`w` tip displacement m, `rotation` rad, `alpha_r` rad, `U_r` m/s,
    `F_l`, `F_t` N, powers W; with an `electrical` block `V` V and `P_el` W); `result`, the solver's outcome as a code of `RESULT_NAMES` (0 = success; text by
    [`result_message`][]);
    `fraction_outside_table` (share of samples outside the CFD grid);
    `max_abs_alpha_r` (rad); `U` (m/s).
    """

    t: jnp.ndarray
    y: jnp.ndarray
    out: dict
    result: jnp.ndarray
    fraction_outside_table: jnp.ndarray
    max_abs_alpha_r: jnp.ndarray
    U: jnp.ndarray

    @property
    def w(self):
        return self.out["w"]

    @property
    def ok(self):
        return self.result == 0


def sample_times(t1, fs, t0=0.0):
    """Uniform sample times from `t0` to `t1` (s, both included when on the grid) at `fs` (Hz)."""
    if not (fs > 0 and t1 > t0):
        raise ValueError(f"need fs > 0 and t1 > t0, got fs={fs}, t0={t0}, t1={t1}")
    n = int(np.floor((t1 - t0) * fs + 1e-9)) + 1
    return t0 + np.arange(n) / fs


def initial_state(model: Harvester, w0=1e-3, v0=0.0):
    """$A_1(0) = w_0/z_1(L)$, $\\dot A_1(0) = v_0/z_1(L)$, higher modes at rest. A patch
    starts uncharged: $V(0) = \\boldsymbol\\theta\\cdot\\mathbf A(0)/C_p$ in open circuit (the
    charge $C_pV - \\boldsymbol\\theta\\cdot\\mathbf A$ is then zero for ever), 0 V with a load.

    **Arguments:** `w0` initial tip displacement (m); `v0` initial tip velocity (m/s).
    """
    z1 = model.modal().z_tip[0]
    n = model.n_modes
    y0 = jnp.zeros(model.n_state)
    y0 = y0.at[0].set(w0 / z1).at[n].set(v0 / z1)
    el = model.electrical
    if el is not None:
        V0 = model.modal().theta[0] * y0[0] / el.C_p
        y0 = y0.at[2 * n].set(jnp.where(el.open_circuit, V0, 0.0))
    return y0


def _solve_impl(
    model, table, U, y0, w0, v0, ts, n, solver, controller, dt0, max_steps, adjoint, meter
):
    """One solve, saved at `ts`; only the first `n` samples are real (the rest repeat the last
    time, padding to a size bucket), so the summaries are masked to them."""
    import diffrax

    modal = model.modal()
    interp = table.interpolator()
    if y0 is None:
        y0 = initial_state(model, w0, v0)
    args = (model, modal, table, interp, U)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(vector_field),
        solver,
        ts[0],
        ts[-1],
        dt0,
        y0,
        args=args,
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=controller,
        max_steps=max_steps,
        throw=False,
        adjoint=adjoint,
        progress_meter=meter,
    )
    ys = sol.ys
    out = jax.vmap(lambda t, y: observe(model, modal, table, interp, U, t, y))(ts, ys)
    real = jnp.arange(ts.shape[0]) < n
    outside = table.outside(out["U_r"], out["alpha_r"]) & real
    return Trajectory(
        t=ts,
        y=ys,
        out=out,
        result=_result_code(sol.result),
        fraction_outside_table=jnp.sum(outside.astype(float)) / n,
        max_abs_alpha_r=jnp.max(jnp.where(real, jnp.abs(out["alpha_r"]), 0.0)),
        U=U,
    )


_solve = exported(_solve_impl)


def _traced(x):
    """Python floats as float64 arrays, so that new values are traced, not compiled in."""
    return float_array(x) if isinstance(x, float | int) and type(x) is not bool else x


def _concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def simulate(
    model: Harvester,
    U,
    table: ForceTable | None = None,
    *,
    t1=None,
    fs=100.0,
    ts=None,
    w0=1e-3,
    v0=0.0,
    y0=None,
    adaptive: bool = True,
    dt=2e-3,
    rtol=1e-8,
    atol=1e-10,
    solver=None,
    max_steps: int = 2**20,
    throw: bool = True,
    adjoint=None,
    check: bool = True,
    progress: bool = False,
    _n=None,
) -> Trajectory:
    """Integrate the harvester from rest-plus-perturbation and sample it.

    **Arguments:**

    - `model`: the [`Harvester`][].
    - `U`: $U_\\infty$ (m/s), > 0.
    - `table`: the [`ForceTable`][] (default: the embedded one).
    - `t1`, `fs`: end time (s) and sampling rate (Hz) of the output, from t = 0; or
    - `ts`: explicit increasing sample times (s), the first being the initial time.
    - `w0`, `v0`: initial tip displacement (m) and velocity (m/s), or `y0` a full state.
    - `adaptive`: PID-controlled steps (`rtol`, `atol`) if True, else fixed steps of `dt` (s).
    - `solver`: a diffrax solver, `Tsit5()` by default.
    - `max_steps`: solver step budget; generous by default (see the README on adjoints).
    - `throw`: raise on solver failure; with False, `Trajectory.result` carries the status.
    - `adjoint`: a diffrax adjoint; `RecursiveCheckpointAdjoint()` by default.
    - `check`: outside a transformation (jit, grad, vmap), check the run against what the
      model is valid for ([`feh_jax.validity`][]) and emit each violation as a
      [`feh_jax.ValidityWarning`][].
    - `progress`: a tqdm bar of the integration on stderr (diffrax's `TqdmProgressMeter`);
      its host callback keeps that program out of the persistent compilation cache.

    **Compilation:** U, the initial state, every model and table parameter, `rtol`, `atol`
    and `dt` are traced values: new values reuse the compiled program. The number of samples
    is padded to a size bucket (`feh_jax._compile.bucket`), so a new `t1` or `fs` compiles at
    most once per bucket; the returned `Trajectory` holds only the real samples. A new
    solver, `adaptive`, `max_steps`, `adjoint`, `n_modes` or set of effects compiles anew.

    **Returns:** a [`Trajectory`][].

    **Raises:** `TypeError` for a wrong type, or a table passed where `U` belongs;
    `ValueError` for a concrete `t1`, `fs` or fixed step `dt` that is not finite and > 0, a
    non-finite initial state, a U that is not finite and > 0 or lies more than ten times
    beyond the table's fastest speed ([`ForceTable`][]`.check_speed`).
    """
    import diffrax

    table = table_in_order("simulate", model, U, table)
    if ts is None:
        if t1 is None:
            raise ValueError("give either t1 (with fs) or ts")
        _check_positive("t1", t1, "s")
        _check_positive("fs", fs, "Hz")
        _check_memory(int(float(t1) * float(fs)) + 1, model)
        ts = sample_times(float(t1), float(fs))
    if not isinstance(ts, jax.core.Tracer):
        ts = np.asarray(ts, dtype=float)
    if ts.ndim != 1 or ts.shape[0] < 2:
        raise ValueError(f"ts must be 1-D with at least 2 times, got shape {ts.shape}")
    # `_n` (private): `ts` is already padded beyond its first `_n` real samples (sweeps).
    n = ts.shape[0] if _n is None else _n
    if isinstance(ts, np.ndarray) and _n is None:
        # Pad the saved times to a bucket by repeating the last one: the solve still ends at
        # the real t1, and the extra samples are cut off below.
        ts = np.concatenate([ts, np.full(bucket(n) - n, ts[-1])])
    ts = float_array(ts)
    if y0 is not None:
        y0 = float_array(y0)
        if y0.shape != (model.n_state,):
            raise ValueError(f"y0 must have shape ({model.n_state},), got {y0.shape}")
    U = float_array(U)
    if not _concrete(U):
        U = eqx.error_if(U, U <= 0, "flow speed U must be > 0")
    elif not bool(U > 0):
        raise ValueError(f"flow speed U must be > 0, got {float(U)}")
    else:
        _check_speed(float(U), table)
    _check_start_and_step(w0, v0, y0, None if adaptive else dt)
    model, table = jax.tree.map(_traced, (model, table))
    solver = diffrax.Tsit5() if solver is None else solver
    if adaptive:
        controller = diffrax.PIDController(rtol=_traced(rtol), atol=_traced(atol))
        dt0 = None
    else:
        controller = diffrax.ConstantStepSize()
        dt0 = _traced(dt)
    adjoint = diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint
    # Inside a sweep's program (`_n` given) the solve is traced in place: a nested jit there
    # would be traced and then batched a second time.
    _check_size(ts, model, max_steps, None if adaptive or not _concrete(dt) else float(dt))
    solve = _solve if _n is None else _solve_impl
    tr = solve(
        model,
        table,
        U,
        y0,
        _traced(w0),
        _traced(v0),
        ts,
        float_array(n),
        solver,
        controller,
        dt0,
        max_steps,
        adjoint,
        diffrax.TqdmProgressMeter() if progress else diffrax.NoProgressMeter(),
    )
    if _n is None and ts.shape[0] != n:
        tr = _first(tr, n)
    if throw:
        tr = _raise_on_failure(tr, model, table, U)
    # Validity is checked on concrete values only: under the user's grad, jit or vmap the
    # model or the trajectory is traced (the integer result code may still be concrete).
    leaves = jax.tree.leaves((model, table, U, tr.w))
    if check and _n is None and all(map(_concrete, leaves)):
        warn(check_run(model, tr, table), stacklevel=2)
    return tr


@functools.partial(jax.jit, static_argnums=1)
def _first(tr: Trajectory, n: int) -> Trajectory:
    """The first `n` samples of a padded trajectory (one small program per size)."""
    size = tr.t.shape[0]
    return jax.tree.map(lambda a: a[:n] if a.ndim and a.shape[0] == size else a, tr)


def _raise_on_failure(tr: Trajectory, model, table, U) -> Trajectory:
    """Raise the solver's message on failure: in Python when the result is concrete, else
    (under the user's jit or vmap) through `eqx.error_if`. A failure past static
    divergence says so instead of suggesting more steps."""
    if _concrete(tr.result):
        code = int(np.max(np.asarray(tr.result)))
        if code != 0:
            err = RuntimeError(f"simulate: {result_message(code)}")
            _explain_failure(model, table, U, err)
            raise err
        return tr
    return eqx.error_if(tr, tr.result != 0, "simulate: the solver failed (see Trajectory.result)")


# Peak memory per output sample and per saved float, measured on 1e5 and 4e5 samples of the
# default model (1.2-1.5 kB a sample for 14 saved floats): the state, the observed outputs
# and their copies through diffrax, vmap and the host transfer.
_BYTES_PER_FLOAT = 12 * 8


def _memory_limit():
    try:
        return 0.5 * os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # pragma: no cover - non-POSIX
        return 8e9


def _check_positive(name, value, unit):
    """Refuse a concrete time, rate or step that is not finite and > 0 (`inf` or `nan`
    would overflow the sample count or fill the run with NaN)."""
    if _concrete(value) and not (np.isfinite(v := float(np.asarray(value))) and v > 0):
        raise ValueError(f"simulate: {name} must be finite and > 0 ({unit}), got {v}")


def _check_start_and_step(w0, v0, y0, dt):
    """Refuse a concrete initial state that is not finite, and a fixed step `dt` (None:
    adaptive) that is not finite and > 0 (a negative or NaN step filled rows with inf)."""
    for name, x in (("w0", w0), ("v0", v0)) if y0 is None else (("y0", y0),):
        if _concrete(x) and not np.all(np.isfinite(np.asarray(x))):
            raise ValueError(f"simulate: {name} must be finite, got {np.asarray(x)}")
    if dt is not None:
        _check_positive("dt (the fixed step)", dt, "s")


def _check_speed(U: float, table):
    """Refuse an infinite U, or one far beyond the table's speeds (`ForceTable.check_speed`)."""
    if not np.isfinite(U):
        raise ValueError(f"simulate: flow speed U must be finite, got {U}")
    if _concrete(table.U):
        table.check_speed("simulate", U)


def _check_memory(n, model):
    """Refuse `n` output samples that cannot fit in memory, before anything is allocated."""
    need = n * (2 * model.n_modes + 9 + len(model.effects)) * _BYTES_PER_FLOAT
    limit = _memory_limit()
    if need > limit:
        raise ValueError(
            f"simulate: {n:.3g} output samples need about {need / 1e9:.3g} GB of memory, more "
            f"than the {limit / 1e9:.3g} GB allowed (half of this machine's); lower the "
            f"sampling rate (fs), shorten t1, or run in pieces (each from the last state, "
            f"y0=traj.y[-1])"
        )


def _check_size(ts, model, max_steps, dt):
    """Refuse a run that cannot fit in memory or in the step budget, before it starts."""
    _check_memory(int(ts.shape[0]), model)
    try:
        span = float(ts[-1] - ts[0])
    except jax.errors.ConcretizationTypeError:  # traced times: only the shape is known
        return
    if dt is not None and span / dt > max_steps:
        raise ValueError(
            f"simulate: {span:.4g} s at a fixed step of {dt:.3g} s is {span / dt:.3g} steps, "
            f"beyond max_steps = {max_steps}; raise max_steps or run in pieces"
        )


def _explain_failure(model, table, U, err):
    """Re-raise a solver failure past static divergence as what it is."""
    try:
        d = static_divergence(model, float(U), table) if float(U) > 0 else {"past": False}
    except Exception:  # the explanation must never hide the original error
        return
    if d["past"]:
        at = "" if d["velocity"] is None else f" at U = {d['velocity']:.4g} m/s"
        raise RuntimeError(
            f"simulate: the tip diverged (static divergence{at}; this run has U = "
            f"{float(U):.4g} m/s): the rest position is statically unstable, so no step "
            f"budget helps"
        ) from err
