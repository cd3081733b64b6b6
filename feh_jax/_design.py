"""Design by gradient: maximise the mean electrical power on the steady limit cycle.

$$\\max_{\\mathbf p}\\ \\frac1{n_U}\\sum_U \\log\\overline{P}_{el}(\\mathbf p, U)
  \\quad\\text{s.t.}\\quad \\max|\\alpha_r| \\le \\alpha_{max},\\
  \\max|\\vartheta_L| \\le \\vartheta_{max},\\ s_{static} \\ge s_{min},$$

with $\\overline P_{el}$ the Hann-weighted mean of $V^2/R$ over the last `window` seconds of a fixed-step
transient ([`transient_steady_state`][]), $\\alpha_{max}$ the table's last angle (the
quasi-steady data end there), $\\vartheta_L$ the tip rotation (small-deflection limit) and
$s_{static}$ the smallest eigenvalue of the static stiffness $\\mathbf M S$ over $K_{11}$
(the margin to static divergence). Each parameter moves in the coordinates its class
declares (log for a positive one, signed ones scaled by their start: the map of calibration,
`feh_jax._coordinates`). Constraints enter as quadratic exterior penalties and
each one's activity is reported.

**The steady-state evaluator is one function** (`evaluator(model, U, settings, table)`): a
transient by default; another (for example one built on the periodic orbit of
[`feh_jax.harvester_orbit`][], with implicit gradients of the steady state) can replace it without
touching the optimiser, as long as it returns the same dict of traced scalars.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._coordinates import chart
from ._defaults import OLD_ORDER, check_load, default_electrical, table_in_order
from ._force_table import ForceTable
from ._jsonio import write_json
from ._model import Harvester
from ._simulate import simulate
from ._spectra import oscillation
from ._stability import rest_margins
from ._sweep import sweep

__all__ = [
    "DesignSettings",
    "DesignResult",
    "transient_steady_state",
    "optimize_design",
    "power_map",
]


@dataclasses.dataclass(frozen=True)
class DesignSettings:
    """Settings of [`optimize_design`][].

    - `t1`, `window`, `dt`, `w0`: the transient (s), the averaging window at its end (s),
      the fixed Tsit5 step (s) and the initial tip displacement (m);
    - `steps`, `learning_rate`, `tol`: iterations, the initial trust radius of each
      coordinate and the radius at which it stops, in the (log) coordinates;
    - `rotation_max_deg`: the small-deflection limit of the tip rotation (deg);
    - `static_margin_min`: the least $\\lambda_{min}(\\mathbf MS)/K_{11}$;
    - `penalty`: weight of the squared constraint violations;
    - `grid_halfwidth`, `grid_points`, `grid_rtol`: the local grid check, in the (log)
      coordinates, and by how much (in log power) a grid point may beat the optimum.
    """

    t1: float = 40.0
    window: float = 10.0
    dt: float = 5e-3
    w0: float = 5e-3
    steps: int = 40
    learning_rate: float = 0.1
    tol: float = 0.005
    rotation_max_deg: float = 10.0
    static_margin_min: float = 0.005
    penalty: float = 100.0
    grid_halfwidth: float = 0.15
    grid_points: int = 7
    grid_rtol: float = 1e-3


def transient_steady_state(
    model: Harvester, U, settings: DesignSettings | None = None, table: ForceTable | None = None
) -> dict:
    """Steady-state measures of one design at speed `U` (m/s), through a transient of
    `settings` ([`DesignSettings`][]) on `table` (default: the embedded one).

    **Returns:** traced scalars `P_el` (W, mean $V^2/R$ over the window), `max_alpha_r`
    (rad), `max_rotation` (rad), `static_margin` (dimensionless) and `ok` (solver status).

    **Raises:** `TypeError` for the order of versions up to 0.2, `(model, table, U, settings)`.
    """
    table = table_in_order(
        "transient_steady_state", model, U, table, args="U, settings", old=OLD_ORDER
    )
    s = DesignSettings() if settings is None else settings
    ts = jnp.asarray(np.arange(int(round(s.t1 / s.dt)) + 1) * s.dt)
    tr = simulate(
        model,
        U,
        table,
        ts=ts,
        w0=s.w0,
        adaptive=False,
        dt=s.dt,
        throw=False,
        max_steps=len(ts) + 16,
    )
    late = ts >= s.t1 - s.window
    # Hann weights over the window: the mean of a periodic signal then converges fast with
    # the window's length, whatever the period (a plain mean is off by up to 1/periods).
    hann = jnp.where(late, jnp.sin(jnp.pi * (ts - (s.t1 - s.window)) / s.window) ** 2, 0.0)
    mean = lambda x: jnp.sum(hann * x) / jnp.sum(hann)
    peak = lambda x: jnp.max(jnp.where(late, jnp.abs(x), 0.0))
    _, static = rest_margins(model, table, U)
    return {
        "P_el": mean(tr.out["P_el"]),
        "max_alpha_r": peak(tr.out["alpha_r"]),
        "max_rotation": peak(tr.out["rotation"]),
        "static_margin": -static / model.modal().K[0, 0],
        "ok": tr.result == 0,
    }


@dataclasses.dataclass
class DesignResult:
    """What [`optimize_design`][] found (SI units). `to_dict` is `optimize.json`."""

    parameters: dict
    start: dict
    objective_W: float
    baseline_W: float
    per_U: list
    constraints: dict
    grid_check: dict
    history: list
    model: Harvester = dataclasses.field(repr=False)

    @property
    def gain(self):
        return self.objective_W / self.baseline_W if self.baseline_W > 0 else float("inf")

    def to_dict(self) -> dict:
        d = {k: v for k, v in dataclasses.asdict(self).items() if k != "model"}
        d["gain"] = self.gain
        return d

    def save(self, path):
        write_json(path, self.to_dict())


def optimize_design(
    model: Harvester,
    U,
    free,
    table: ForceTable | None = None,
    objective: str = "power",
    settings: DesignSettings | None = None,
    evaluator=transient_steady_state,
    log=None,
) -> DesignResult:
    """Maximise the mean electrical power by gradient over the params.json paths `free`.

    **Arguments:** `model` (with an `electrical` block and a finite load R); `U` one
    speed or several (m/s; the objective is the mean log power over them); `free`, e.g.
    `["electrical.R", "vi.m"]`; `table` (default: the embedded one); `objective` (only
    `"power"`); `settings` ([`DesignSettings`][]); `evaluator(model, U, settings, table)`
    the steady-state function (module docstring).

    **Returns:** a [`DesignResult`][] with the optimum, the start (`baseline_W`), each
    constraint's value, bound and activity, and a local grid check per free parameter.

    **Raises:** `TypeError` for the order of versions up to 0.2, `(model, table, U, free)`.
    """
    table = table_in_order("optimize_design", model, U, table, args="U, free", old=OLD_ORDER)
    if objective != "power":
        raise ValueError(f"objective must be 'power', got {objective!r}")
    if model.electrical is None:
        raise ValueError("optimize_design needs a model with an electrical block")
    free = list(free)
    if not free:
        raise ValueError("free must name at least one parameter path")
    s = DesignSettings() if settings is None else settings
    Us = jnp.atleast_1d(jnp.asarray(U, dtype=float))
    # The coordinates each parameter's class declares (log for a positive one, signed for
    # one that may be zero or negative): the map of calibration and diagnosis.
    ch = chart(model, free, table, float(jnp.max(Us)))
    alpha_max = table.edges()[2]
    rot_max = np.deg2rad(s.rotation_max_deg)
    build = lambda u: ch.to_model(model, u, table)

    def loss(u):
        m = build(u)
        r = jax.vmap(lambda U_: evaluator(m, U_, s, table))(Us)
        g = {
            "max_abs_alpha_r": jnp.max(r["max_alpha_r"]) / alpha_max - 1.0,
            "tip_rotation": jnp.max(r["max_rotation"]) / rot_max - 1.0,
            "static_divergence_margin": 1.0 - jnp.min(r["static_margin"]) / s.static_margin_min,
        }
        obj = jnp.mean(jnp.log(jnp.maximum(r["P_el"], 1e-30)))
        pen = sum(jnp.maximum(v, 0.0) ** 2 for v in g.values())
        return -obj + s.penalty * pen, (r, g)

    u0 = jnp.asarray(ch.start)
    u_best, history = _coordinate_search(loss, u0, s, build, free, log)
    f = eqx.filter_jit(loss)

    def summary(u_):
        val, (r, g) = f(u_)
        return (
            float(val),
            {k: np.asarray(v) for k, v in r.items()},
            {k: float(v) for k, v in g.items()},
        )

    _, r_best, g_best = summary(u_best)
    _, r0, _ = summary(u0)
    m_best = build(u_best)
    return DesignResult(
        parameters={p: float(m_best.get(p)) for p in free},
        start={p: float(model.get(p)) for p in free},
        objective_W=float(np.mean(r_best["P_el"])),
        baseline_W=float(np.mean(r0["P_el"])),
        per_U=[
            {"U": float(Ui), "P_el_W": float(P), "P_el_start_W": float(P0)}
            for Ui, P, P0 in zip(np.asarray(Us), r_best["P_el"], r0["P_el"], strict=True)
        ],
        constraints=_constraints(r_best, g_best, alpha_max, s),
        grid_check=_grid_check(summary, build, u_best, free, ch.kinds, s),
        history=history,
        model=m_best,
    )


def _coordinate_search(loss, u0, s: DesignSettings, build, free, log):
    """`(u, history)`: monotone coordinate steps on `loss(u) -> (value, aux)` from `u0`.

    Guided by the gradient's sign, one trust radius per coordinate: a step that does not
    lower the loss (or blows up, e.g. escapes the table) is tried the other way, then
    refused with the radius halved; an accepted one grows it. The transient objective has
    cliffs (loss of the limit cycle) and coordinates of very different sensitivity, where
    one joint step (and Adam's momentum) failed."""
    vg = eqx.filter_jit(jax.value_and_grad(loss, has_aux=True))
    u, delta = u0, np.full(len(free), s.learning_rate)
    (val, (r, _)), grad = vg(u)
    val = float(val)
    if not (np.isfinite(val) and np.all(np.isfinite(np.asarray(grad)))):
        raise ValueError("the starting design's transient is not finite; start elsewhere")
    history = []
    for k in range(s.steps):
        history.append(
            {
                "step": k,
                "loss": val,
                "trust_radius": delta.tolist(),
                "P_el_W": [float(x) for x in r["P_el"]],
                **{p: float(build(u).get(p)) for p in free},
            }
        )
        if log:
            log(f"  step {k}: P_el = {np.asarray(r['P_el']) * 1e3} mW, loss {val:.6f}")
        if np.all(delta < s.tol):
            break
        i = int(np.argmax(np.where(delta >= s.tol, delta, -1.0)))
        sign = -np.sign(float(grad[i])) or 1.0
        accepted = False
        for direction in (sign, -sign):
            u_try = u.at[i].add(direction * delta[i])
            (v_try, (r_try, _)), grad_try = vg(u_try)
            v_try = float(v_try)
            good = np.isfinite(v_try) and np.all(np.isfinite(np.asarray(grad_try)))
            if good and v_try < val and bool(np.all(r_try["ok"])):
                u, val, r, grad = u_try, v_try, r_try, grad_try
                delta[i] *= 1.5
                accepted = True
                break
        if not accepted:
            delta[i] *= 0.5
    return u, history


def _grid_check(summary, build, u_best, free, kinds, s: DesignSettings) -> dict:
    """Local grid check: each free coordinate alone, the others at the optimum."""
    offsets = np.linspace(-s.grid_halfwidth, s.grid_halfwidth, s.grid_points)
    grid = {}
    for i, p in enumerate(free):
        vals, P, losses = [], [], []
        for d in offsets:
            ui = u_best.at[i].add(d)
            v, r_i, _ = summary(ui)
            vals.append(float(build(ui).get(p)))
            P.append(float(np.mean(r_i["P_el"])))
            losses.append(v)
        losses = np.nan_to_num(np.array(losses), nan=np.inf).tolist()
        grid[p] = {
            "values": vals,
            "P_el_W": P,
            "loss": losses,
            "optimum_is_best": bool(np.argmin(losses) == len(offsets) // 2),
            # The transient map is piecewise smooth at fine scales (C1 table; README,
            # Gradients), so the flat top of log P is resolved to about 1e-4: confirmed
            # when no grid point beats the optimum by more than `grid_rtol` in log power.
            "confirmed": bool(losses[len(offsets) // 2] <= min(losses) + s.grid_rtol),
            "best_grid_gain": float(np.exp(losses[len(offsets) // 2] - min(losses))),
            "coordinate": {"signed": "linear"}.get(kinds[i], kinds[i]),
        }
    return grid


def _constraints(r_best, g_best, alpha_max, s: DesignSettings) -> dict:
    """Each constraint's value, bound, unit, violation measure `g` and activity."""
    bounds = {
        "max_abs_alpha_r": (
            np.rad2deg(np.max(r_best["max_alpha_r"])),
            np.rad2deg(alpha_max),
            "deg",
        ),
        "tip_rotation": (np.rad2deg(np.max(r_best["max_rotation"])), s.rotation_max_deg, "deg"),
        "static_divergence_margin": (
            float(np.min(r_best["static_margin"])),
            s.static_margin_min,
            "lambda_min(M S)/K11 >=",
        ),
    }
    return {
        k: {
            "value": float(bounds[k][0]),
            "bound": float(bounds[k][1]),
            "unit": bounds[k][2],
            "g": g_best[k],
            "active": bool(g_best[k] > -0.01),
            "violated": bool(g_best[k] > 0.01),
        }
        for k in g_best
    }


def power_map(model: Harvester, U, R, table: ForceTable | None = None, **sweep_kw) -> dict:
    """Mean electrical power over a grid of speeds `U` (m/s) and loads `R` (ohm), one
    vmapped [`feh_jax.sweep`][] over `U` x `electrical.R`, on `table` (default: the
    embedded one).

    **Returns:** `U`, `R`, `P_el_W`, `V_amplitude_V`, `efficiency` and `status` (shape
    `(nU, nR)`), and per speed `R_opt_ohm` (the grid maximum refined by a parabola in log R;
    None where the maximum lies on the grid's edge or no lane is ok), `P_opt_W` and
    `efficiency_opt`.

    **Raises:** `TypeError` for the order of versions up to 0.2, `(model, table, U, R)`;
    `ValueError` for a load R <= 0 ohm.
    """
    table = table_in_order("power_map", model, U, table, args="U, R", old=OLD_ORDER)
    if model.electrical is None:
        raise ValueError("power_map needs a model with an electrical block")
    U = np.atleast_1d(np.asarray(U, float))
    R = np.atleast_1d(check_load("power_map", R))
    sw = sweep(model, U, table, critical=False, **{"electrical.R": R}, **sweep_kw)
    shape = (len(U), len(R))
    status = np.array(sw.status).reshape(shape)
    P = np.where(status == "ok", sw.P_el_W.reshape(shape), np.nan)
    eta = np.where(status == "ok", sw.efficiency.reshape(shape), np.nan)
    R_opt, P_opt, eta_opt = [], [], []
    x = np.log(R)
    for i in range(len(U)):
        row = P[i]
        if not np.any(np.isfinite(row)):
            R_opt.append(None), P_opt.append(None), eta_opt.append(None)
            continue
        j = int(np.nanargmax(row))
        P_opt.append(float(row[j]))
        eta_opt.append(float(eta[i, j]))
        if 0 < j < len(R) - 1 and np.all(np.isfinite(row[j - 1 : j + 2])):
            c = np.polyfit(x[j - 1 : j + 2], np.log(row[j - 1 : j + 2]), 2)
            R_opt.append(float(np.exp(-c[1] / (2 * c[0]))) if c[0] < 0 else float(R[j]))
        else:
            R_opt.append(None)
    return {
        "U": U,
        "R": R,
        "P_el_W": P,
        "V_amplitude_V": sw.V_amplitude_V.reshape(shape),
        "efficiency": eta,
        "status": status,
        "R_opt_ohm": R_opt,
        "P_opt_W": P_opt,
        "efficiency_opt": eta_opt,
    }


def design_start(model: Harvester, U, table: ForceTable | None = None, *, t1=40.0, log=None):
    """The model an electrical design starts from: `model` with the default PZT patch
    ([`feh_jax.default_electrical`][]) where it has no electrical block, and an open circuit
    given the load that matches the patch's capacitance at the open-circuit oscillation,
    $R_0 = 1/(\\omega C_p)$, $\\omega = 2\\pi f$ the frequency of a `t1`-s transient at `U`.

    **Arguments:** `model`; `U` the flow speed (m/s) of the transient; `table` (default: the
    embedded one); `t1` its length (s); `log` a callback for what was chosen.

    **Returns:** the [`Harvester`][] to optimise, with a finite load R (ohm).
    """
    table = table_in_order("design_start", model, U, table)
    log = log or (lambda msg: None)
    if model.electrical is None:
        log("no electrical block: attaching the default PZT patch (electrical.json)")
        model = model.with_electrical(default_electrical())
    if np.isfinite(float(model.electrical.R)):
        return model
    f = oscillation(simulate(model, U, table, t1=t1, fs=100.0, w0=5e-3))["frequency_Hz"]
    R0 = 1.0 / (2 * np.pi * f * float(model.electrical.C_p))
    log(f"open circuit at {f:.3f} Hz: starting from R = 1/(omega C_p) = {R0:.4g} ohm")
    return model.set("electrical.R", R0)
