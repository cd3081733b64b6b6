"""The harvester's branch of limit cycles: [`feh_jax.continuation`][] started from the
rest branch's first Hopf point ([`feh_jax.rest_bifurcations`][]), or from an orbit seeded
by a transient, with the rest branch's bifurcations added to the branch's.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ._continuation import Branch, continuation
from ._defaults import OLD_ORDER, table_in_order
from ._hopf import cycle_side, hopf_cycle, hopf_normal_form
from ._model import vector_field
from ._orbit import harvester_orbit, orbit_guess
from ._stability import rest_bifurcations
from ._validity import deflection_limit

__all__ = ["harvester_continuation"]


@dataclasses.dataclass(frozen=True)
class _HarvesterArgs:
    """`make_args` for the harvester: the vector field's args at parameter value `p`."""

    param: str

    def __call__(self, p, base):
        model, table, U = base
        if self.param == "U":
            U = p
        else:
            model = model.set(self.param, p)
        return (model, model.modal(), table, table.interpolator(), jnp.asarray(U, dtype=float))


def harvester_continuation(
    model,
    p_range,
    table=None,
    *,
    param="U",
    U=None,
    n_steps: int = 96,
    amplitude_scale=5e-3,
    eps=1e-4,
    ds=0.05,
    ds_max=0.5,
    max_points: int = 150,
    rest_points: int = 401,
    start: str = "eigenvector",
) -> Branch:
    """The harvester's branch of limit cycles in `param` over `p_range` (`(start, stop)`).

    Starts at the first destabilising Hopf point of the rest branch in the range, or else
    from an orbit seeded by a transient at the range's start. At a Hopf point, `start`
    chooses the first orbit: `"eigenvector"` (default) an orbit of tip amplitude `eps` m
    along the critical eigenvector at the point, or `"normal_form"` the cycle that
    [`hopf_normal_form`][] predicts 1 % of the range past the point, on its side (falling
    back to the eigenvector where the first Lyapunov coefficient is not finite or its cycle
    does not exist). Both give the same branch; on the Parkinson-Smith harvester the normal
    form's amplitude 2.2 % past the Hopf point is half the orbit's (3.2e-5 against 6.2e-5 m;
    the table is a cubic spline, whose third derivative is only piecewise constant), so the
    default starts at a fixed small amplitude instead. `Branch.status` says which was used.
    The rest branch's Hopf and divergence points are added to `Branch.bifurcations`
    (amplitude 0).

    **Arguments:** `model` the [`Harvester`][]; `p_range` (m/s for `param="U"`, else the
    path's SI unit); `table` the [`ForceTable`][] (default: the embedded one); `param` "U"
    or a params.json path (with `U` the fixed speed, m/s); `n_steps` steps per period;
    `amplitude_scale` the tip amplitude (m) that scales the state in the arclength; `ds`,
    `ds_max`, `max_points` as in [`continuation`][].

    **Returns:** a [`Branch`][] whose `amplitude` is the tip's half peak to peak (m); its
    `warnings` also say where the amplitude passes the small-deflection limit
    ([`feh_jax.validity`][]).

    **Raises:** `TypeError` for the old order `(model, table, p_range)`.
    """
    table = table_in_order(
        "harvester_continuation", model, p_range, table, args="p_range", old=OLD_ORDER
    )
    if param != "U" and U is None:
        raise ValueError(f"continuation in {param!r} needs the fixed flow speed U (m/s)")
    if start not in ("normal_form", "eigenvector"):
        raise ValueError(f"start must be 'normal_form' or 'eigenvector', got {start!r}")
    if param != "U":
        model.get(param)  # names a wrong path early
    lo, hi = sorted(float(v) for v in p_range)
    rest = rest_bifurcations(model, lo, hi, table, param=param, U=U, n=rest_points)
    n = model.n_modes
    z = np.asarray(model.modal().z_tip)
    extra = np.zeros(model.n_state - 2 * n)  # the voltage of an electrical block
    forward = float(p_range[1]) >= float(p_range[0])
    hopfs = [b for b in rest if b["type"] == "hopf" and b["direction"] == "destabilising"]
    if not forward:
        hopfs = hopfs[::-1]
    base = (model, table, 0.0 if U is None else float(U))
    kw = dict(
        p_range=p_range,
        base=base,
        make_args=_HarvesterArgs(param),
        section=np.r_[np.zeros(n), z, extra],
        observable=np.r_[z, np.zeros(n), extra],
        n_steps=n_steps,
        ds=ds,
        ds_max=ds_max,
        max_points=max_points,
        param=param,
    )

    def y_scale(a_modal, om):  # tip amplitude a_modal z_tip, velocity om times it
        return np.r_[np.full(n, a_modal), np.full(n, om * a_modal), extra + 1.0]

    if hopfs:
        h = hopfs[0]
        kw["y_scale"] = y_scale(amplitude_scale / abs(z[0]), h["omega_rad_s"])
        br = _from_hopf(model, h, start, eps, abs(z[0]), 0.01 * (hi - lo), kw)
    else:
        p0 = float(p_range[0])
        m0, U0 = (model, p0) if param == "U" else (model.set(param, p0), U)
        g = orbit_guess(m0, U0, table)
        if g is None:
            return Branch.empty(param, "no Hopf point in range and no oscillation at its start")
        orb = harvester_orbit(m0, U0, table, y0=g[0], T=g[1], n_steps=n_steps)
        kw["y_scale"] = y_scale(
            max(float(orb.half_peak_to_peak_m), 1e-6) / abs(z[0]), 2 * np.pi / float(orb.T)
        )
        br = continuation(vector_field, orb.y0, orb.T, p0, **kw)
    br.warnings += _past_small_deflection(model, br)
    br.bifurcations = sorted(
        br.bifurcations
        + [{"type": b["type"], "p": b["p"], "amplitude": 0.0, "index": -1} for b in rest],
        key=lambda b: b["p"],
    )
    return br


def _from_hopf(model, h, start, eps, z_tip, dp, kw):
    """The harvester's branch from the rest branch's Hopf point `h`: the first orbit of tip
    amplitude `eps` (m; `z_tip` the first mode's tip value) along its eigenvector, or with
    `start="normal_form"` the normal form's cycle `dp` past it where that cycle exists (see
    [`harvester_continuation`][]); `kw` the arguments of [`continuation`][]."""
    rest_state = np.zeros(model.n_state)
    used, hopf = "eigenvector", (h["eigenvector"], h["omega_rad_s"], eps / z_tip)
    if start == "normal_form":
        nf = hopf_normal_form(
            vector_field, rest_state, h["p"], make_args=kw["make_args"], base=kw["base"]
        )
        if np.isfinite(nf["l1"]) and nf["l1"] != 0:
            side = cycle_side(nf)
            if hopf_cycle(nf, rest_state, side * dp, section=kw["section"]) is not None:
                used, hopf = f"normal_form ({nf['criticality']})", dict(nf, dp=dp)
    br = continuation(
        vector_field, rest_state, None, h["p"], hopf=hopf, min_amplitude=0.1 * eps, **kw
    )
    br.status = f"{br.status}; started from the Hopf point by {used}"
    return br


def _past_small_deflection(model, br):
    """The warning of a branch whose tip amplitude passes the small-deflection limit."""
    L = float(model.beam.L)
    limit = deflection_limit(model) * L
    past = np.nonzero(np.asarray(br.amplitude) > limit)[0]
    if not past.size:
        return []
    return [
        f"the branch's tip amplitude reaches {np.max(br.amplitude) * 1e3:.3g} mm, past the "
        f"small-deflection limit {limit * 1e3:.3g} mm (|w|/L = {limit / L:.3g}) for "
        f"{past.size} points, first at {br.param} = {br.p[past[0]]:.4g}: the linear beam does not "
        "hold there"
    ]
