"""Vectorised parameter sweeps (vmap), linear stability, and sharding across devices.

`sweep(model, U, table)` runs one simulation per lane in a single `vmap`: over flow
speeds, over any other parameter, or over the grid of several. Each lane reports its steady
amplitude and frequency, the mean power terms, max |alpha_r| and a status, with
`throw=False` so that one failing lane never fails the batch or fills it with NaN.

When several devices exist, the lanes are sharded over a 1-D `jax.sharding.Mesh` of all of
them (`NamedSharding(mesh, PartitionSpec("lanes"))`); the results are identical to the
single-device sweep.

**Linear stability.** The Jacobian of the vector field at rest (`jax.jacfwd`) gives the
eigenvalues at each speed: an eigenvalue with a positive real part means motion grows from
rest (the onset velocity is where the largest real part crosses zero); a negative
eigenvalue of the static stiffness block means static divergence (the divergence velocity
is where it crosses zero).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import threading

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ._compile import bucket, exported, float_array
from ._defaults import entry_table
from ._fit import SimSettings, simulate_record
from ._force_table import ForceTable
from ._model import Harvester, rest_jacobian
from ._power import power_balance
from ._simulate import Trajectory
from ._spectra import oscillation

__all__ = [
    "STATUS",
    "SweepResult",
    "sweep",
    "rest_eigenvalues",
    "critical_velocities",
    "rest_bifurcations",
]

STATUS = ("ok", "decayed", "static_divergence", "left_table", "solver_failure")


def rest_eigenvalues(model: Harvester, table: ForceTable, U):
    """Eigenvalues (1/s) of the Jacobian of the vector field at rest, at speed `U` (m/s)."""
    return jnp.linalg.eigvals(rest_jacobian(model, table, U)[0])


def _margins(model, table, U):
    """(growth, static): the largest real part of the rest eigenvalues (> 0: motion grows
    from rest), and minus the smallest eigenvalue of the static stiffness
    $S = -\\partial\\ddot{\\mathbf A}/\\partial\\mathbf A$ (> 0: static divergence)."""
    n = model.n_modes
    J, modal = rest_jacobian(model, table, U)
    if model.electrical is not None:
        J = _open_circuit_reduced(model, modal, J)
    growth = jnp.max(jnp.linalg.eigvals(J).real)
    # M S is symmetric for the conservative part; its eigenvalues' signs are S's.
    S = -J[n : 2 * n, :n]
    static = -jnp.min(jnp.linalg.eigvals(modal.M @ S).real)
    return growth, static


_margins_jit = exported(_margins)


def _open_circuit_reduced(model, modal, J):
    """The rest Jacobian with a patch. With a finite load it is `J` itself (at rest the
    charge leaks away, so the static stiffness is the short-circuit one). In open circuit
    the charge $C_pV - \\boldsymbol\\theta\\cdot\\mathbf A$ is conserved (a zero eigenvalue);
    at zero charge $V = \\boldsymbol\\theta\\cdot\\mathbf A/C_p$, and the reduced $2N$ Jacobian
    carries the open-circuit stiffening. It is padded with a decoupled -1e9 1/s on the voltage
    row so that both branches have one shape."""
    n = model.n_modes
    el = model.electrical
    reduced = J.at[n : 2 * n, :n].add(jnp.outer(J[n : 2 * n, 2 * n], modal.theta / el.C_p))
    reduced = reduced.at[2 * n, :].set(0.0).at[:, 2 * n].set(0.0).at[2 * n, 2 * n].set(-1e9)
    return jnp.where(el.open_circuit, reduced, J)


def critical_velocities(model, table, U_min, U_max, n=401):
    """Onset (galloping from rest) and static-divergence velocities in `[U_min, U_max]`
    (m/s), from the rest branch's bifurcations ([`rest_bifurcations`][]).

    The onset is the first destabilising Hopf point: a complex pair crossing into the right
    half plane. A real eigenvalue turning positive (strong negative damping, or divergence)
    is not an onset of galloping.

    **Returns:** `{"onset_velocity", "divergence_velocity", "onset_below_range",
    "crossings"}`: the velocities (`None` where no crossing lies in the range),
    `onset_below_range` True when the rest position already has a growing mode at `U_min`,
    and `crossings` every rest bifurcation `{type, U, direction}`, in increasing U.
    """
    bifs = rest_bifurcations(model, table, U_min, U_max, n=n)
    hopf = [b["p"] for b in bifs if b["type"] == "hopf" and b["direction"] == "destabilising"]
    div = [b["p"] for b in bifs if b["type"] == "divergence" and b["direction"] == "destabilising"]
    g0 = float(_margins_jit(model, table, float_array(U_min))[0])
    return {
        "onset_velocity": hopf[0] if hopf else None,
        "divergence_velocity": div[0] if div else None,
        "onset_below_range": bool(g0 > 0),
        "crossings": [{"type": b["type"], "U": b["p"], "direction": b["direction"]} for b in bifs],
    }


def _with_param(model, param, p, U):
    """(model, U) at parameter value `p`: `param` is "U" or a params.json path."""
    if param == "U":
        return model, p
    return model.set(param, p), U


def _rest_counts(model, table, param, p, U):
    """(complex pairs with Re > 0, static margin, rest Jacobian) at `p`."""
    m, u = _with_param(model, param, p, U)
    J, modal = rest_jacobian(m, table, u)
    lam = jnp.linalg.eigvals(J)
    osc = jnp.abs(lam.imag) > 1e-9 * jnp.maximum(jnp.abs(lam), 1e-300)
    n_unstable = jnp.sum(osc & (lam.real > 0))
    n = model.n_modes
    static = -jnp.min(jnp.linalg.eigvals(modal.M @ (-J[n : 2 * n, :n])).real)
    return n_unstable, static, J


@exported
def _rest_scan(model, table, param, ps, U):
    """[`_rest_counts`][] at every `ps` in one vmap (module-level with traced `ps` and `U`:
    repeated scans and refinements of one model structure compile once)."""
    return jax.vmap(lambda p: _rest_counts(model, table, param, p, U))(ps)


def rest_bifurcations(model, table, p_min, p_max, *, param="U", U=None, n=401):
    """Bifurcations of the rest position between `p_min` and `p_max`: Hopf points (a complex
    pair of the rest Jacobian crossing the imaginary axis) and static divergence (an
    eigenvalue of the static stiffness crossing zero). Each crossing of the `n`-point scan is
    refined by rescanning its bracket with `n` points, five times (to about
    $(p_{max}-p_{min})/n^6$), so every call reuses one compiled program.

    **Arguments:** `param` "U" (m/s) or a params.json path (then `U` is the fixed speed);
    `n` the scan's points.

    **Returns:** a list, in increasing `p`, of `{"type": "hopf" | "divergence", "p",
    "direction": "destabilising" | "restabilising", "omega_rad_s" (Hopf only),
    "eigenvector" (Hopf only, complex state vector)}`.
    """
    U_arg = None if U is None else float_array(U)

    def scan(ps):
        cnt, stat, J = _rest_scan(model, table, param, float_array(ps), U_arg)
        return np.asarray(cnt), np.asarray(stat) > 0, np.asarray(J)

    def refine(lo, hi, which, side0):
        """The bracket's last point on `side0` and first past it, after five rescans."""
        for _ in range(5):
            qs = np.linspace(lo, hi, n)
            v = scan(qs)[which]
            k = int(np.argmax(v != side0))
            if k == 0:  # no change inside (it sits at lo to rounding)
                break
            lo, hi = qs[k - 1], qs[k]
        return 0.5 * (lo + hi), scan(np.full(n, 0.5 * (lo + hi)))[2][0]

    ps = np.linspace(p_min, p_max, n)
    cnt, stat, _ = scan(ps)
    out = []
    for i in range(n - 1):
        if cnt[i] != cnt[i + 1]:
            p, J = refine(ps[i], ps[i + 1], 0, cnt[i])
            lam, vec = np.linalg.eig(J)
            k = int(np.argmin(np.abs(lam.real) + 1e9 * (lam.imag <= 0)))
            if not (
                lam[k].imag > 1e-6 * np.abs(lam).max() and abs(lam[k].real) < 1e-6 * abs(lam[k])
            ):
                # A complex pair meeting on the real axis (Re > 0 on both sides): not a Hopf.
                continue
            out.append(
                {
                    "type": "hopf",
                    "p": float(p),
                    "direction": "destabilising" if cnt[i + 1] > cnt[i] else "restabilising",
                    "omega_rad_s": float(lam[k].imag),
                    "eigenvector": vec[:, k],
                }
            )
        if stat[i] != stat[i + 1]:
            p, _ = refine(ps[i], ps[i + 1], 1, stat[i])
            out.append(
                {
                    "type": "divergence",
                    "p": float(p),
                    "direction": "destabilising" if stat[i + 1] else "restabilising",
                }
            )
    return sorted(out, key=lambda b: b["p"])


@dataclasses.dataclass
class SweepResult:
    """Per-lane results of [`sweep`][] (NumPy arrays of shape `(lanes,)`).

    **Fields:** `axes` {name: values of each lane}; `amplitude_m`, `frequency_Hz`,
    `P_f_to_VI_W`, `P_f_to_b_W`, `max_abs_alpha_r_deg`; `status` (strings of `STATUS`);
    `growth_rate` (1/s, largest real part of the rest eigenvalues); `grid_shape`;
    `onset_velocity` (the first destabilising Hopf point), `divergence_velocity` (m/s or
    None, U sweeps only); `crossings`, every rest bifurcation `{type, U, direction}`;
    `n_devices`;
    `warnings`, per lane the list of validity warnings ([`feh_jax.validity`][]) as strings; with
    a piezoelectric patch `P_el_W` (mean power into the load), `V_amplitude_V` (half the
    steady peak-to-peak voltage) and `efficiency`
    $\\eta = \\overline P_{el}/(\\tfrac12\\rho_f U^3 D\\,s)$, else None.
    """

    axes: dict
    amplitude_m: np.ndarray
    frequency_Hz: np.ndarray
    P_f_to_VI_W: np.ndarray
    P_f_to_b_W: np.ndarray
    max_abs_alpha_r_deg: np.ndarray
    status: list
    growth_rate: np.ndarray
    grid_shape: tuple
    onset_velocity: float | None = None
    divergence_velocity: float | None = None
    onset_below_range: bool = False
    n_devices: int = 1
    warnings: list = dataclasses.field(default_factory=list)
    P_el_W: np.ndarray | None = None
    V_amplitude_V: np.ndarray | None = None
    efficiency: np.ndarray | None = None
    crossings: list = dataclasses.field(default_factory=list)
    stable: list = dataclasses.field(default_factory=list)
    method_used: list = dataclasses.field(default_factory=list)

    @property
    def U(self):
        return self.axes["U"]

    def to_dict(self) -> dict:
        d = {}
        for k, v in dataclasses.asdict(self).items():
            if isinstance(v, np.ndarray):
                d[k] = [None if not np.isfinite(x) else float(x) for x in v]
            elif k == "axes":
                d[k] = {a: [float(x) for x in np.asarray(b)] for a, b in v.items()}
            else:
                d[k] = v
        d.update({k: d["axes"][k] for k in d["axes"]})
        return d

    def save_json(self, path):
        with open(path, "w") as fh:
            json.dump(self.to_dict(), fh, indent=2)
            fh.write("\n")

    def save_npz(self, path):
        arrays = {k: v for k, v in dataclasses.asdict(self).items() if isinstance(v, np.ndarray)}
        arrays.update({f"axis_{k}": np.asarray(v) for k, v in self.axes.items()})
        np.savez(path, status=np.array(self.status), grid_shape=np.array(self.grid_shape), **arrays)


def _lane_model(model, names, values):
    m = model
    for name, v in zip(names, values, strict=True):
        if name == "rho_f":
            m = eqx.tree_at(lambda h: h.fluid.rho_f, m, v)
        elif name != "U":
            m = m.set(m.resolve(name), v)
    return m


# Host work to run in a background thread while the next sweep's lanes compute.
_BESIDE: list = []


def beside_lanes(fn) -> None:
    """Run `fn()` in a background thread once the next [`sweep`][] has dispatched its lanes,
    so that host work that needs no result overlaps their computation instead of following
    it: the CLI's import of matplotlib for the sweep figure (0.3 s; XLA computes the lanes
    on one core, with Python's lock released). An exception in `fn` stays in its thread."""
    _BESIDE.append(fn)


def _start_beside():
    while _BESIDE:
        threading.Thread(target=_BESIDE.pop(0), daemon=True).start()


@exported
def _run_lanes(model, table, x, names, ts, n, dt, w0, max_steps):
    """All lanes in one vmap; module-level so that repeated sweeps compile once. `ts` is
    padded to a size bucket beyond its `n` real samples (`feh_jax._compile`)."""

    def lane(values):
        m = _lane_model(model, names, values)
        U = values[names.index("U")] if "U" in names else None
        traj = simulate_record(m, table, U, w0, ts, SimSettings(), n=n, max_steps=max_steps, dt=dt)
        growth, static = _margins(m, table, U)
        return traj, growth, static

    return jax.vmap(lane)(x)


def _lane_warnings(model, table, names, values, traj, static):
    """Validity warnings of every lane, from the numbers the lanes already carry."""
    from ._validity import check_values, deflection_limit, static_divergence

    # With U the only axis the model is the same in every lane, so one divergence speed
    # serves all; along other axes only "past divergence" (static > 0) is known per lane.
    U_div = None
    if names == ("U",):
        U_div = static_divergence(model, table, float(values[:, 0].max()))["velocity"]
    w_limit = deflection_limit(model)
    out = []
    for i, v in enumerate(values):
        lane = dict(zip(names, v, strict=True))
        U = lane.get("U")
        w = np.asarray(traj.out["w"][i])
        rot = np.abs(np.asarray(traj.out["rotation"][i]))
        fin = np.isfinite(w)
        where = "lane " + ", ".join(f"{k} = {x:.4g}" for k, x in lane.items())
        issues = check_values(
            U=U,
            table=table,
            L=float(lane.get("L", model.beam.L)),
            w_limit=w_limit,
            fraction_outside=float(traj.fraction_outside_table[i]),
            max_rotation_rad=float(np.nanmax(rot)) if np.isfinite(rot).any() else None,
            max_abs_w=float(np.abs(w[fin]).max()) if fin.any() else None,
            divergence_velocity=U_div,
            past_divergence=bool(static[i] > 0),
            solver_ok=int(traj.result[i]) == 0 and bool(fin.all()),
            where=where,
        )
        out.append([str(x) for x in issues])
    return out


@exported
def _orbit_lanes(model, table, x, names, y0s, Ts, n_steps):
    """The periodic orbit of every lane in one vmap (module-level: compiled once, and stored
    for the next process, `feh_jax._compile.exported`)."""
    from ._orbit import _differentiable, _harvester_orbit_impl, half_peak_to_peak

    # Forward mode only (no gradients through a sweep): the plain stage loop traces faster.
    solver = _differentiable(None, "lax")

    def lane(values, y0, T):
        m = _lane_model(model, names, values)
        U = values[names.index("U")]
        o = _harvester_orbit_impl(m, table, U, y0, T, n_steps, solver, 1e-10, 1e-12, 30, False)
        bal = o.mean("P_fluid_beam_velocity") if "fluid_beam_velocity" in m.effect_names else 0.0
        if "fluid_beam_position" in m.effect_names:
            bal = bal + o.mean("P_fluid_beam_position")
        if m.electrical is not None:
            pel, vamp = o.mean("P_el"), half_peak_to_peak(o.out["V"])
        else:
            pel = vamp = jnp.asarray(jnp.nan)
        return (
            o.result,
            o.amplitude_m,
            o.frequency_Hz,
            o.mean("P_f_to_VI"),
            bal,
            o.max_abs_alpha_r,
            o.stable,
            o.residual,
            pel,
            vamp,
        )

    return jax.vmap(lane)(x, y0s, Ts)


def _refine_by_orbits(res, model, table, traj, x, names, lanes, fs, n_steps):
    """Replace each oscillating lane's transient estimate by its periodic orbit."""
    y0s = np.zeros((x.shape[0], model.n_state))
    Ts = np.ones(x.shape[0])
    seeded = np.zeros(x.shape[0], bool)
    from ._orbit import harvester_section, seed_from_samples

    xv = np.asarray(x)
    c = np.asarray(harvester_section(model))
    for i in range(lanes):
        if res.status[i] not in ("ok", "left_table"):
            continue
        if names != ("U",):  # the section follows the lane's mode shape
            c = np.asarray(harvester_section(_lane_model(model, names, xv[i])))
        g = seed_from_samples(np.asarray(traj.y[i]), np.asarray(traj.out["w"][i]), c, 1.0 / fs)
        if g is not None:
            y0s[i], Ts[i], seeded[i] = g[0], g[1], True
    res.stable = [None] * lanes
    res.method_used = ["transient"] * lanes
    if not seeded.any():
        return
    # Unseeded (and padding) lanes borrow a seeded lane's guess; their result is ignored.
    j = int(np.argmax(seeded))
    y0s[~seeded], Ts[~seeded] = y0s[j], Ts[j]
    out = _orbit_lanes(model, table, x, names, jnp.asarray(y0s), jnp.asarray(Ts), n_steps)
    result, amp, freq, pvi, pfb, amax, stable, resid, pel, vamp = (np.asarray(a) for a in out)
    for i in range(lanes):
        if not seeded[i] or result[i] != 0 or not np.isfinite(amp[i]):
            continue
        res.amplitude_m[i], res.frequency_Hz[i] = amp[i], freq[i]
        res.P_f_to_VI_W[i], res.P_f_to_b_W[i] = pvi[i], pfb[i]
        res.max_abs_alpha_r_deg[i] = np.rad2deg(amax[i])
        if model.electrical is not None:
            res.P_el_W[i], res.V_amplitude_V[i] = pel[i], vamp[i]
        res.stable[i] = bool(stable[i])
        res.method_used[i] = "orbit"


def sweep(
    model: Harvester,
    U=None,
    table: ForceTable | None = None,
    *,
    t1=30.0,
    fs=50.0,
    dt=1e-2,
    w0=1e-3,
    discard=0.5,
    devices=None,
    critical=True,
    method="transient",
    n_steps=128,
    **params,
) -> SweepResult:
    """Sweep flow speed and/or parameters, one vmapped batch of simulations.

    **Arguments:**

    - `model`: the [`Harvester`][].
    - `U`: flow speeds (m/s); a scalar keeps U fixed while other axes vary.
    - `table`: the [`ForceTable`][] (default: the embedded one).
    - `**params`: other axes by params.json key (`beta=[...]`, `m=[...]`, `rho_f=[...]`) or
      by params.json path (`**{"electrical.R": [...]}`); several axes make a full grid (lanes in C order over `U` then the others).
    - `t1`, `fs`, `dt`, `w0`: each lane's run (s, Hz, fixed Tsit5 step s, initial tip m);
      at dt = 10 ms the limit cycle is within 5e-6 in f and 4e-6 in a of a tight adaptive
      solve (`benchmarks/run.py`).
    - `discard`: transient fraction for the steady analysis.
    - `devices`: devices to shard over (default: all of `jax.devices()`).
    - `critical`: for U sweeps, also find the onset and divergence velocities.
    - `method`: `"transient"`, or `"orbit"`: each oscillating lane's transient (use a short
      `t1`, e.g. 5 s) seeds a periodic-orbit Newton solve ([`feh_jax.harvester_orbit`][],
      `n_steps` per period), all lanes in one vmap; the lane then reports the orbit's
      amplitude (half peak to peak), frequency, powers (with an electrical block also
      `P_el_W`, `V_amplitude_V` and the efficiency) and Floquet stability. A lane whose
      Newton solve fails keeps its transient result (`method_used` says which).

    **Returns:** a [`SweepResult`][].
    """
    table = entry_table("sweep", model, U, table)
    if U is None:
        raise ValueError("sweep needs U (m/s): an array of speeds or one speed")
    axes = {"U": np.atleast_1d(np.asarray(U, dtype=float))}
    for k, v in params.items():
        model.resolve(k)  # a ValueError naming the closest valid parameter
        axes[k] = np.atleast_1d(np.asarray(v, dtype=float))
    for k, v in axes.items():
        if v.ndim != 1 or v.size == 0:
            raise ValueError(f"sweep axis {k!r} must be a 1-D array of values")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"sweep axis {k!r} has non-finite values")
    if np.any(axes["U"] <= 0):
        raise ValueError("sweep: every U must be > 0 m/s")
    names = tuple(axes)
    grid = list(itertools.product(*axes.values()))
    values = np.array(grid, dtype=float)
    shape = tuple(len(v) for v in axes.values())
    lanes = len(values)

    devices = jax.devices() if devices is None else list(devices)
    nd = len(devices)
    # Lanes and samples are padded to size buckets, so that a new number of lanes or a new
    # t1 or fs compiles once per bucket; the padding lanes repeat the last one.
    size = bucket(lanes, minimum=8)
    pad = size + (-size) % nd - lanes
    padded = np.concatenate([values, np.repeat(values[-1:], pad, axis=0)]) if pad else values
    # device_put, not jnp.asarray: the same arrays (weak types kept), without the small
    # program jnp.asarray compiles or loads for each new shape (a warm CLI call pays each).
    x = jax.device_put(padded)
    if nd > 1:
        mesh = Mesh(np.array(devices), ("lanes",))
        x = jax.device_put(x, NamedSharding(mesh, PartitionSpec("lanes")))
    n = int(round(float(t1) * float(fs))) + 1
    ts = np.arange(n) / float(fs)
    ts = np.concatenate([ts, np.full(bucket(n) - n, ts[-1])])
    max_steps = bucket(2 * int(np.ceil(float(t1) / float(dt))) + 16)
    traj, growth, static = _run_lanes(
        model,
        table,
        x,
        names,
        jax.device_put(ts),
        jax.device_put(n),
        jax.device_put(float(dt)),
        jax.device_put(float(w0)),
        max_steps,
    )
    _start_beside()  # the lanes are dispatched, not yet computed
    samples = traj.t.shape[1]
    traj = jax.tree.map(
        lambda a: (
            np.asarray(a)[:lanes, :n]
            if a.ndim > 1 and a.shape[1] == samples
            else np.asarray(a)[:lanes]
        ),
        traj,
    )
    growth = np.asarray(growth)[:lanes]
    static = np.asarray(static)[:lanes]

    amp, freq, pvi, pfb, amax, pel, vamp = (np.full(lanes, np.nan) for _ in range(7))
    status = []
    for i in range(lanes):
        tr = Trajectory(
            t=traj.t[i],
            y=traj.y[i],
            out={k: v[i] for k, v in traj.out.items()},
            result=traj.result[i],
            fraction_outside_table=traj.fraction_outside_table[i],
            max_abs_alpha_r=traj.max_abs_alpha_r[i],
            U=traj.U[i],
        )
        w = np.asarray(tr.w)
        if static[i] > 0:
            # The rest position is statically unstable: the tip settles away from it or
            # escapes; the linear analysis says which regime this is, whatever the solver did.
            status.append("static_divergence")
            continue
        if int(tr.result) != 0 or not np.all(np.isfinite(w)):
            # A tip that ran beyond the tabulated angles before the solve broke escaped the
            # table (linear growth without static divergence); anything else is a failure.
            a = np.asarray(tr.out["alpha_r"])
            a = np.abs(a[np.isfinite(a)])
            escaped = a.size and a.max() > table.edges()[2]
            status.append("left_table" if escaped else "solver_failure")
            continue
        amax[i] = np.rad2deg(float(tr.max_abs_alpha_r))
        o = oscillation(tr, discard)
        tail = w[int(len(w) * 0.9) :]
        if np.ptp(tail) < 1e-2 * w0:
            status.append("decayed")
            amp[i] = 0.5 * np.ptp(tail)
            continue
        elif float(tr.fraction_outside_table) > 0.01:
            status.append("left_table")
        else:
            status.append("ok")
        amp[i], freq[i] = o["amplitude_m"], o["frequency_Hz"]
        bal = power_balance(tr, discard)
        pvi[i], pfb[i] = bal["P_f_to_VI_W"], bal["P_f_to_b_W"]
        if model.electrical is not None:
            pel[i] = bal["P_el_W"]
            V = np.asarray(tr.out["V"])[int(len(w) * discard) :]
            vamp[i] = 0.5 * np.ptp(V)

    res = SweepResult(
        axes=dict(zip(names, values.T, strict=True)),
        amplitude_m=amp,
        frequency_Hz=freq,
        P_f_to_VI_W=pvi,
        P_f_to_b_W=pfb,
        max_abs_alpha_r_deg=amax,
        status=status,
        growth_rate=growth,
        grid_shape=shape,
        n_devices=nd,
    )
    if model.electrical is not None:
        res.P_el_W, res.V_amplitude_V = pel, vamp
    if method == "orbit":
        _refine_by_orbits(res, model, table, traj, x, names, lanes, float(fs), int(n_steps))
    elif method != "transient":
        raise ValueError(f"method must be 'transient' or 'orbit', got {method!r}")
    res.warnings = _lane_warnings(model, table, names, values, traj, static)
    if model.electrical is not None:
        pel = res.P_el_W
        lane = {k: np.asarray(v) for k, v in res.axes.items()}
        U_l = lane["U"]
        rho_f = lane.get("rho_f", float(model.fluid.rho_f))
        D = lane.get("vi.D", float(model.vi.D))
        span = lane.get("vi.span", float(model.vi.span))
        res.efficiency = pel / (0.5 * rho_f * U_l**3 * D * span)
    if critical and names == ("U",) and lanes > 1:
        c = critical_velocities(model, table, float(axes["U"].min()), float(axes["U"].max()))
        res.onset_velocity = c["onset_velocity"]
        res.divergence_velocity = c["divergence_velocity"]
        res.onset_below_range = c["onset_below_range"]
        res.crossings = c["crossings"]
    return res
