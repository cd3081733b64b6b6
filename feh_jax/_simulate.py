"""Time integration of the modal ODE with diffrax, and the sampled outputs.

Adaptive Tsit5 with a PID controller by default; a fixed step is one argument away. All in
float64 (enabled when `feh_jax` is imported).
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._force_table import ForceTable
from ._model import Harvester, observe, vector_field

__all__ = ["Trajectory", "simulate", "initial_state", "sample_times"]


class Trajectory(eqx.Module):
    """A simulated record, sampled at `t`.

    **Fields:** `t` (s); `y` state `(T, 2N)`; `out`, a dict of sampled outputs of
    [`feh_jax.observe`][] (`w` tip displacement m, `rotation` rad, `alpha_r` rad, `U_r` m/s,
    `F_l`, `F_t` N, powers W; with an `electrical` block `V` V and `P_el` W); `result`, the diffrax result code (0 = success);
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


@eqx.filter_jit
def _solve(model, table, U, y0, ts, solver, controller, dt0, max_steps, throw, adjoint):
    modal = model.modal()
    interp = table.interpolator()
    U = jnp.asarray(U, dtype=float)
    U = eqx.error_if(U, U <= 0, "flow speed U must be > 0")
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
        throw=throw,
        adjoint=adjoint,
    )
    ys = sol.ys
    out = jax.vmap(lambda t, y: observe(model, modal, table, interp, U, t, y))(ts, ys)
    outside = table.outside(out["U_r"], out["alpha_r"])
    return Trajectory(
        t=ts,
        y=ys,
        out=out,
        result=sol.result._value,
        fraction_outside_table=jnp.mean(outside.astype(float)),
        max_abs_alpha_r=jnp.max(jnp.abs(out["alpha_r"])),
        U=U,
    )


def simulate(
    model: Harvester,
    table: ForceTable,
    U,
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
) -> Trajectory:
    """Integrate the harvester from rest-plus-perturbation and sample it.

    **Arguments:**

    - `model`: the [`Harvester`][].
    - `table`: the [`ForceTable`][].
    - `U`: $U_\\infty$ (m/s), > 0.
    - `t1`, `fs`: end time (s) and sampling rate (Hz) of the output, from t = 0; or
    - `ts`: explicit increasing sample times (s), the first being the initial time.
    - `w0`, `v0`: initial tip displacement (m) and velocity (m/s), or `y0` a full state.
    - `adaptive`: PID-controlled steps (`rtol`, `atol`) if True, else fixed steps of `dt` (s).
    - `solver`: a diffrax solver, `Tsit5()` by default.
    - `max_steps`: solver step budget; generous by default (see the README on adjoints).
    - `throw`: raise on solver failure; with False, `Trajectory.result` carries the status.
    - `adjoint`: a diffrax adjoint; `RecursiveCheckpointAdjoint()` by default.

    **Returns:** a [`Trajectory`][].
    """
    if ts is None:
        if t1 is None:
            raise ValueError("give either t1 (with fs) or ts")
        ts = sample_times(float(t1), float(fs))
    ts = jnp.asarray(ts, dtype=float)
    if ts.ndim != 1 or ts.shape[0] < 2:
        raise ValueError(f"ts must be 1-D with at least 2 times, got shape {ts.shape}")
    if y0 is None:
        y0 = initial_state(model, w0, v0)
    y0 = jnp.asarray(y0, dtype=float)
    if y0.shape != (model.n_state,):
        raise ValueError(f"y0 must have shape ({model.n_state},), got {y0.shape}")
    solver = diffrax.Tsit5() if solver is None else solver
    if adaptive:
        controller = diffrax.PIDController(rtol=rtol, atol=atol)
        dt0 = None
    else:
        controller = diffrax.ConstantStepSize()
        dt0 = float(dt)
    adjoint = diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint
    return _solve(model, table, U, y0, ts, solver, controller, dt0, max_steps, throw, adjoint)
