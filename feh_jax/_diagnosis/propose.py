"""Stage 2 of a diagnosis: the candidates and where their fits start.

Coefficients start at zero (the effect absent), except where the fit is not convex there:
`St` of `vortex_shedding` starts from the extra spectral line ($St = f_{line}D/U$) and
`F_v` from the line's amplitude through the linear forced response.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .._coordinates import Chart, chart
from .line_starts import line_starts
from .measure import Data
from .settings import Setup

__all__ = ["Proposal", "propose", "shedding_starts"]


@dataclasses.dataclass(frozen=True)
class Proposal:
    """The candidates and their starts: the `chart` of the parameter columns (their start
    values, charts and scales: the library's one map, `feh_jax._coordinates.Chart`);
    `starts` {candidate: [{path: value}, ...]} the starts tried per candidate ({} means the
    chart's start values); `shedding` the lines' support of the shedding starts;
    `candidates` (vortex_shedding dropped without any extra line); `hold` {candidate:
    paths} held in a first fit (see `feh_jax._diagnosis.rounds`), `fix` {candidate: paths}
    those of them present at their start values there (a frequency from a line)."""

    chart: Chart
    starts: dict
    shedding: list
    candidates: tuple
    hold: dict = dataclasses.field(default_factory=dict)
    fix: dict = dataclasses.field(default_factory=dict)

    def theta(self, theta, over) -> np.ndarray:
        """`theta` with the coordinates of the values `over` {path: value}."""
        paths = self.chart.paths
        values = np.asarray(self.chart.v0).copy()
        for p, v in over.items():
            values[paths.index(p)] = v
        x = self.chart.to_coordinates(values)
        th = theta.copy()
        for p in over:
            th[paths.index(p)] = x[paths.index(p)]
        return th


def propose(setup: Setup, data: Data, log) -> Proposal:
    """The starts, from the model's values and, for vortex shedding, the data."""
    full, quiet, paths, U = setup.full, setup.quiet, setup.paths, data.U
    candidates = list(setup.candidates)
    v0 = np.array([float(full.get(p)) for p in paths])
    starts = {c: [{}] for c in candidates}  # per candidate, the starts to try {path: value}
    shedding_support = []
    if "vortex_shedding" in candidates:
        sh = shedding_starts(quiet, data.found, U, data.f0)
        if not sh:
            candidates.remove("vortex_shedding")
            starts.pop("vortex_shedding")
            log("vortex_shedding: no extra spectral line in any record; not a candidate")
        else:
            pv = {k: f"effects.vortex_shedding.{k}" for k in ("St", "F_v")}
            v0[paths.index(pv["St"])], v0[paths.index(pv["F_v"])] = sh[0]["St"], sh[0]["F_v"]
            starts["vortex_shedding"] = [{pv[k]: x[k] for k in pv} for x in sh]
            shedding_support = sh
            log(
                "vortex_shedding: starts from the extra lines, St = "
                + ", ".join(f"{x['St']:.4g}" for x in sh)
            )
    # A start of beta at or beyond static divergence (every candidate absent) moves below it.
    ch = chart(full, paths, setup.table, float(np.max(U)), values=v0, off=setup.cand_paths, log=log)
    # The shedding frequency from a line is accurate to ~1 mHz, and its basin is that narrow:
    # chi2 rises 60-fold 0.2 % away (measured on the hidden-shedding proof case), so a joint
    # first step with F_v still off can leave it. St is held while F_v fits first.
    hold = {"vortex_shedding": ("effects.vortex_shedding.St",)} if shedding_support else {}
    # The same for any other coefficient that declares itself a frequency: its starts are
    # the lines' values, and it is held there while the effect's other coefficients fit.
    fix = {}
    for c in candidates:
        if c == "vortex_shedding":
            continue
        tried, held = _line_starts(full, c, data, log)
        if tried:
            starts[c], hold[c], fix[c] = tried, held, held
    return Proposal(ch, starts, shedding_support, tuple(candidates), hold, fix)


def _line_starts(full, name, data, log) -> tuple:
    """`(starts, held)`: per start, {path: value} for the coefficients of effect `name`,
    those that declare `Coefficient.lines` from the records' extra lines ([] when it has
    none), and the paths of those (held in a first fit)."""
    effect = full.effect(name)
    kinds = {k: effect.info(k).lines for k in effect.coefficients if effect.info(k).lines}
    if not kinds:
        return [], ()
    D = float(full.vi.D)
    per = {k: line_starts(kind, data.found, data.U, data.f0, D) for k, kind in kinds.items()}
    n = min(len(v) for v in per.values())
    if n == 0:
        log(f"{name}: no extra spectral line for {sorted(kinds)}; starts from the given values")
        return [], ()
    log(
        f"{name}: starts from the extra lines, "
        + "; ".join(f"{k} = " + ", ".join(f"{x:.5g}" for x in v[:n]) for k, v in per.items())
    )
    # A line's power is quadratic in its force: a coefficient beside the frequency that
    # starts at zero has no gradient there. It starts at its declared typical scale.
    rest = {
        f"effects.{name}.{k}": effect.info(k).typical(0.0) * (effect.info(k).sign or 1)
        for k in effect.coefficients
        if k not in kinds and float(getattr(effect, k)) == 0.0 and effect.info(k).scale
    }
    held = tuple(f"effects.{name}.{k}" for k in kinds)
    return [rest | {f"effects.{name}.{k}": v[i] for k, v in per.items()} for i in range(n)], held


def shedding_starts(full, found, U, f0, tol_Hz=0.08, k_max=4, n_starts=2):
    r"""Starts for `vortex_shedding` from the extra lines of the records.

    A shedding force at $f_v = St\,U/D$ shows in the tip record as a line at $f_v$ and as
    combination tones $|f_v \pm k f_0|$ with the limit cycle at $f_0$, and the tones are
    often stronger than the line itself. Every line of every record, read as such a tone
    ($|k| \le$ `k_max`), proposes an St; an St is supported by a record when one of its
    lines lies within `tol_Hz` of a tone of $St\,U/D$. The best-supported St values (records,
    then lines) are the starts, and each gets $F_v$ from the linear forced response of the
    mode at the matched line, $F_v = a\,\zeta\,|\omega_0^2-\omega_v^2|/z_1(L)^2$.
    """
    D = float(full.vi.D)
    modal = full.modal()
    z1, zeta = float(modal.z_tip[0]), float(modal.zeta)
    ks = np.arange(-k_max, k_max + 1)
    props = []
    for i, ls in enumerate(found):
        for ln in ls:
            fv = ln["frequency_Hz"] + ks * f0[i]
            props += [float(x * D / U[i]) for x in fv if x > 0.5]
    if not props:
        return []
    scored = []
    for St in props:
        recs, nlines, amps = 0, 0, []
        for j, ls in enumerate(found):
            fv = St * U[j] / D
            tones = np.abs(fv + ks * f0[j])
            hit = [ln for ln in ls if np.min(np.abs(tones - ln["frequency_Hz"])) < tol_Hz]
            recs += bool(hit)
            nlines += len(hit)
            # The line at f_v itself (k = 0), when seen, sets the force.
            direct = [ln for ln in ls if abs(ln["frequency_Hz"] - fv) < tol_Hz]
            if direct:
                dw2 = abs((2 * np.pi * f0[j]) ** 2 - (2 * np.pi * fv) ** 2)
                amps.append(direct[0]["amplitude_m"] * zeta * dw2 / z1**2)
        scored.append((recs, nlines, St, np.median(amps) if amps else None))
    scored.sort(key=lambda x: (-x[0], -x[1]))
    out = []
    for recs, nlines, St, Fv in scored:
        if any(abs(St / o["St"] - 1) < 0.02 for o in out):
            continue
        if Fv is None:  # no direct line: size the force from the strongest tone
            j = int(np.argmax([max([ln["amplitude_m"] for ln in ls], default=0) for ls in found]))
            a = max(ln["amplitude_m"] for ln in found[j])
            fv = St * U[j] / D
            Fv = a * zeta * abs((2 * np.pi * f0[j]) ** 2 - (2 * np.pi * fv) ** 2) / z1**2
        out.append({"St": float(St), "F_v": float(Fv), "support": [int(recs), int(nlines)]})
        if len(out) == n_starts:
            break
    return out
