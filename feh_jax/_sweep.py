"""Vectorised parameter sweeps (vmap) and sharding across devices.

`sweep(model, U, table)` runs one simulation per lane in a single `vmap`: over flow
speeds, over any other parameter, or over the grid of several. Each lane reports its steady
amplitude and frequency, the mean power terms, max |alpha_r| and a status, with
`throw=False` so that one failing lane never fails the batch or fills it with NaN. The
status `static_divergence`, each lane's growth rate and the onset and divergence velocities
come from the rest position's linear stability (`feh_jax._stability`); with
`method="orbit"` each oscillating lane is refined to its periodic orbit (`feh_jax._orbit`).

When several devices exist, the lanes are sharded over a 1-D `jax.sharding.Mesh` of all of
them (`NamedSharding(mesh, PartitionSpec("lanes"))`); the results are identical to the
single-device sweep.
"""

from __future__ import annotations

import dataclasses
import itertools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ._beside_lanes import start_beside_lanes
from ._bounded import run_status
from ._compile import bucket, exported
from ._defaults import table_in_order
from ._fit import SimSettings, simulate_record
from ._force_table import ForceTable
from ._jsonio import atomic_path, write_json
from ._model import Harvester
from ._orbit import (
    _differentiable,
    _harvester_orbit_impl,
    half_peak_to_peak,
    harvester_section,
    seed_from_samples,
)
from ._power import power_balance
from ._simulate import Trajectory
from ._spectra import dominant_harmonic, oscillation
from ._stability import critical_velocities, rest_margins, static_divergence
from ._validity import check_values, deflection_limit

__all__ = ["STATUS", "SweepResult", "sweep"]

STATUS = ("ok", "decayed", "static_divergence", "left_table", "solver_failure", "unbounded")


@dataclasses.dataclass
class SweepResult:
    """Per-lane results of [`sweep`][] (NumPy arrays of shape `(lanes,)`).

    **Fields:** `axes` {name: values of each lane}; `amplitude_m` (m, the amplitude of the
    tip's fundamental, as in [`feh_jax.oscillation`][], for every method),
    `half_peak_to_peak_m` (m, half the steady peak-to-peak tip motion), `frequency_Hz`,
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
    half_peak_to_peak_m: np.ndarray | None = None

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
        """Write `to_dict()` as strict JSON (non-finite values as null), atomically."""
        write_json(path, self.to_dict())

    def save_npz(self, path):
        """Write the arrays, the status and the axes as one `.npz` file, atomically."""
        arrays = {k: v for k, v in dataclasses.asdict(self).items() if isinstance(v, np.ndarray)}
        arrays.update({f"axis_{k}": np.asarray(v) for k, v in self.axes.items()})
        status, shape = np.array(self.status), np.array(self.grid_shape)
        # A file object, so that numpy does not append ".npz" to the temporary name.
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            np.savez(fh, status=status, grid_shape=shape, **arrays)


def _lane_model(model, names, values):
    """The model of one lane: `model` with the lane's `values` of the axes `names` (U is
    not a model parameter and is skipped)."""
    m = model
    for name, v in zip(names, values, strict=True):
        if name == "rho_f":
            m = eqx.tree_at(lambda h: h.fluid.rho_f, m, v)
        elif name != "U":
            m = m.set(m.resolve(name), v)
    return m


@exported
def _run_lanes(model, table, x, names, ts, n, dt, w0, max_steps):
    """All lanes in one vmap; module-level so that repeated sweeps compile once. `ts` is
    padded to a size bucket beyond its `n` real samples (`feh_jax._compile`)."""

    def lane(values):
        m = _lane_model(model, names, values)
        U = values[names.index("U")] if "U" in names else None
        traj = simulate_record(m, table, U, w0, ts, SimSettings(), n=n, max_steps=max_steps, dt=dt)
        growth, static = rest_margins(m, table, U)
        return traj, growth, static

    return jax.vmap(lane)(x)


def _grid(model, U, params):
    """The sweep's axes `{name: values}` (checked) and the lanes' values in C order."""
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
    return axes, np.array(list(itertools.product(*axes.values())), dtype=float)


def _dispatch(model, table, values, names, devices, t1, fs, dt, w0):
    """Run every lane (padded, sharded over `devices`) and bring the real lanes back to the
    host: `(x, traj, growth, static)`, `x` the padded lanes on the devices."""
    lanes, nd = len(values), len(devices)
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
    put = jax.device_put
    traj, growth, static = _run_lanes(
        model, table, x, names, put(ts), put(n), put(float(dt)), put(float(w0)), max_steps
    )
    start_beside_lanes()  # the lanes are dispatched, not yet computed
    samples = traj.t.shape[1]

    def real(a):
        a = np.asarray(a)
        return a[:lanes, :n] if a.ndim > 1 and a.shape[1] == samples else a[:lanes]

    traj = jax.tree.map(real, traj)
    return x, traj, np.asarray(growth)[:lanes], np.asarray(static)[:lanes]


def _lane(traj, i) -> Trajectory:
    """Lane `i` of the host copy of the lanes' trajectories."""
    return Trajectory(
        t=traj.t[i],
        y=traj.y[i],
        out={k: v[i] for k, v in traj.out.items()},
        result=traj.result[i],
        fraction_outside_table=traj.fraction_outside_table[i],
        max_abs_alpha_r=traj.max_abs_alpha_r[i],
        U=traj.U[i],
    )


def _transient_results(model, table, traj, static, w0, discard, L=None):
    """Each lane's status and steady results from its transient: `(status, columns)`,
    `columns` the arrays `amplitude_m, frequency_Hz, P_f_to_VI_W, P_f_to_b_W,
    max_abs_alpha_r_deg, P_el_W, V_amplitude_V, half_peak_to_peak_m` (NaN where a lane has
    none); `amplitude_m` is the fundamental's amplitude, as in `oscillation`. A finite lane
    whose tip passes its beam's length `L` (m, per lane; None: not checked) is `unbounded`,
    without numbers (`feh_jax._bounded`)."""
    lanes = len(static)
    cols = tuple(np.full(lanes, np.nan) for _ in range(8))
    amp, freq, pvi, pfb, amax, pel, vamp, hpp = cols
    status = []
    for i in range(lanes):
        tr = _lane(traj, i)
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
        if L is not None and run_status(w, L[i]) == "unbounded":
            status.append("unbounded")  # no cantilever tip moves past its length
            continue
        amax[i] = np.rad2deg(float(tr.max_abs_alpha_r))
        o = oscillation(tr, discard)
        k = int(len(w) * 0.9)
        tail = w[k:]
        if np.ptp(tail) < 1e-2 * w0:
            status.append("decayed")
            # The fundamental of the last tenth, the size the motion has decayed to.
            amp[i] = dominant_harmonic(np.asarray(tr.t)[k:], tail)["amplitude_m"]
            hpp[i] = 0.5 * np.ptp(tail)
            continue
        status.append("left_table" if float(tr.fraction_outside_table) > 0.01 else "ok")
        amp[i], freq[i] = o["amplitude_m"], o["frequency_Hz"]
        hpp[i] = o["half_peak_to_peak_m"]
        bal = power_balance(tr, discard)
        pvi[i], pfb[i] = bal["P_f_to_VI_W"], bal["P_f_to_b_W"]
        if model.electrical is not None:
            pel[i] = bal["P_el_W"]
            V = np.asarray(tr.out["V"])[int(len(w) * discard) :]
            vamp[i] = 0.5 * np.ptp(V)
    return status, cols


def _lane_warnings(model, table, names, values, traj, static):
    """Validity warnings of every lane, from the numbers the lanes already carry."""
    # With U the only axis the model is the same in every lane, so one divergence speed
    # serves all; along other axes only "past divergence" (static > 0) is known per lane.
    U_div = None
    if names == ("U",):
        U_div = static_divergence(model, float(values[:, 0].max()), table)["velocity"]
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
            o.half_peak_to_peak_m,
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


def _orbit_seeds(res, model, traj, xv, names, fs):
    """Each oscillating lane's orbit guess from its transient: `(y0s, Ts, seeded)`."""
    lanes = len(res.status)
    y0s = np.zeros((xv.shape[0], model.n_state))
    Ts = np.ones(xv.shape[0])
    seeded = np.zeros(xv.shape[0], bool)
    c = np.asarray(harvester_section(model))
    for i in range(lanes):
        if res.status[i] not in ("ok", "left_table"):
            continue
        if names != ("U",):  # the section follows the lane's mode shape
            c = np.asarray(harvester_section(_lane_model(model, names, xv[i])))
        g = seed_from_samples(np.asarray(traj.y[i]), np.asarray(traj.out["w"][i]), c, 1.0 / fs)
        if g is not None:
            y0s[i], Ts[i], seeded[i] = g[0], g[1], True
    return y0s, Ts, seeded


def _refine_by_orbits(res, model, table, traj, x, names, fs, n_steps):
    """Replace each oscillating lane's transient estimate by its periodic orbit."""
    lanes = len(res.status)
    y0s, Ts, seeded = _orbit_seeds(res, model, traj, np.asarray(x), names, fs)
    res.stable = [None] * lanes
    res.method_used = ["transient"] * lanes
    if not seeded.any():
        return
    # Unseeded (and padding) lanes borrow a seeded lane's guess; their result is ignored.
    j = int(np.argmax(seeded))
    y0s[~seeded], Ts[~seeded] = y0s[j], Ts[j]
    out = _orbit_lanes(model, table, x, names, jnp.asarray(y0s), jnp.asarray(Ts), n_steps)
    result, amp, hpp, freq, pvi, pfb, amax, stable, resid, pel, vamp = (np.asarray(a) for a in out)
    for i in range(lanes):
        if not seeded[i] or result[i] != 0 or not np.isfinite(amp[i]):
            continue
        res.amplitude_m[i], res.frequency_Hz[i] = amp[i], freq[i]
        res.half_peak_to_peak_m[i] = hpp[i]
        res.P_f_to_VI_W[i], res.P_f_to_b_W[i] = pvi[i], pfb[i]
        res.max_abs_alpha_r_deg[i] = np.rad2deg(amax[i])
        if model.electrical is not None:
            res.P_el_W[i], res.V_amplitude_V[i] = pel[i], vamp[i]
        res.stable[i] = bool(stable[i])
        res.method_used[i] = "orbit"


def _efficiency(res, model):
    """$\\eta = \\overline P_{el}/(\\tfrac12\\rho_f U^3 D\\,s)$ of every lane."""
    lane = {k: np.asarray(v) for k, v in res.axes.items()}
    rho_f = lane.get("rho_f", float(model.fluid.rho_f))
    D = lane.get("vi.D", float(model.vi.D))
    span = lane.get("vi.span", float(model.vi.span))
    return res.P_el_W / (0.5 * rho_f * lane["U"] ** 3 * D * span)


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
      by params.json path (`**{"electrical.R": [...]}`); several axes make a full grid
      (lanes in C order over `U` then the others).
    - `t1`, `fs`, `dt`, `w0`: each lane's run (s, Hz, fixed Tsit5 step s, initial tip m);
      at dt = 10 ms the limit cycle is within 5e-6 in f and 4e-6 in a of a tight adaptive
      solve (`benchmarks/run.py`).
    - `discard`: transient fraction for the steady analysis.
    - `devices`: devices to shard over (default: all of `jax.devices()`).
    - `critical`: for U sweeps, also find the onset and divergence velocities.
    - `method`: `"transient"`, or `"orbit"`: each oscillating lane's transient (use a short
      `t1`, e.g. 5 s) seeds a periodic-orbit Newton solve ([`feh_jax.harvester_orbit`][],
      `n_steps` per period), all lanes in one vmap; the lane then reports the orbit's
      fundamental amplitude (`amplitude_m`) and half peak to peak, frequency, powers (with an electrical block also
      `P_el_W`, `V_amplitude_V` and the efficiency) and Floquet stability. A lane whose
      Newton solve fails keeps its transient result (`method_used` says which).

    **Returns:** a [`SweepResult`][].
    """
    table = table_in_order("sweep", model, U, table)
    if method not in ("transient", "orbit"):
        raise ValueError(f"method must be 'transient' or 'orbit', got {method!r}")
    axes, values = _grid(model, U, params)
    names = tuple(axes)
    devices = jax.devices() if devices is None else list(devices)
    x, traj, growth, static = _dispatch(model, table, values, names, devices, t1, fs, dt, w0)
    Ls = values[:, names.index("L")] if "L" in names else np.full(len(values), model.beam.L)
    status, cols = _transient_results(model, table, traj, static, w0, discard, Ls)
    amp, freq, pvi, pfb, amax, pel, vamp, hpp = cols
    res = SweepResult(
        axes=dict(zip(names, values.T, strict=True)),
        amplitude_m=amp,
        frequency_Hz=freq,
        P_f_to_VI_W=pvi,
        P_f_to_b_W=pfb,
        max_abs_alpha_r_deg=amax,
        status=status,
        growth_rate=growth,
        grid_shape=tuple(len(v) for v in axes.values()),
        n_devices=len(devices),
        half_peak_to_peak_m=hpp,
    )
    if model.electrical is not None:
        res.P_el_W, res.V_amplitude_V = pel, vamp
    if method == "orbit":
        _refine_by_orbits(res, model, table, traj, x, names, float(fs), int(n_steps))
    res.warnings = _lane_warnings(model, table, names, values, traj, static)
    if model.electrical is not None:
        res.efficiency = _efficiency(res, model)
    if critical and names == ("U",) and len(values) > 1:
        c = critical_velocities(model, float(axes["U"].min()), float(axes["U"].max()), table)
        res.onset_velocity = c["onset_velocity"]
        res.divergence_velocity = c["divergence_velocity"]
        res.onset_below_range = c["onset_below_range"]
        res.crossings = c["crossings"]
    return res
