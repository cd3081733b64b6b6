"""Goodness of fit: are the data explained by the fitted model, within their noise?

Given the z-scored residuals $z_i = r_i/\\sigma_i$ of a fit (each feature of each record,
divided by its noise standard deviation) and the number $p$ of fitted parameters, the
fit is tested with

$$\\chi^2 = \\sum_i z_i^2, \\qquad \\nu = n - p, \\qquad
  p\\text{-value} = Q(\\nu/2, \\chi^2/2),$$

the chi-square survival function ($Q$ the regularised upper incomplete gamma function,
`jax.scipy.special.gammaincc`). The data are **explained** when the p-value is at least the
significance level `ALPHA` = 0.01: a fit that is right is then called wrong once in a
hundred, and a χ² a few times its ν is never called right.

**Unexplained** residuals are those that make the test fail: the largest |z| taken out one
by one until the remaining χ² passes on its remaining degrees of freedom, together with any
single |z| beyond the level that n independent normal residuals exceed with probability
`ALPHA` (Šidák: 3.5 for n = 10, 4.1 for n = 100).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
from jax.scipy.special import gammaincc, ndtri

__all__ = ["ALPHA", "Adequacy", "adequacy", "chi2_sf", "line_pattern", "shrunk_scatter"]

ALPHA = 0.01


def shrunk_scatter(sd, valid=None) -> np.ndarray:
    """Each record's scatter over windows, shrunk half-way (in variance) toward the pooled
    scatter of its feature: a few windows give a noisy standard deviation.

    $$\\sigma_{ij} = \\sqrt{\\tfrac12 s_{ij}^2 + \\tfrac12 \\langle s_{\\cdot j}^2\\rangle},$$

    the mean over the records whose feature $j$ is `valid` (1 where none is).

    **Arguments:** `sd` (R, F) the scatter of feature j of record i; `valid` (R, F) bool
    (None: all). **Returns:** $\\sigma$ (R, F), in the units of `sd`.
    """
    sd = np.asarray(sd, float)
    valid = np.ones(sd.shape, bool) if valid is None else np.asarray(valid, bool)
    pooled = np.array(
        [np.mean(sd[valid[:, j], j] ** 2) if valid[:, j].any() else 1.0 for j in range(sd.shape[1])]
    )
    return np.sqrt(0.5 * sd**2 + 0.5 * pooled[None, :])


def chi2_sf(chi2, dof) -> float:
    """$P(\\chi^2_\\nu \\ge x) = Q(\\nu/2, x/2)$, the chi-square survival function."""
    if dof <= 0:
        return float("nan")
    return float(gammaincc(jnp.asarray(dof / 2.0), jnp.asarray(max(float(chi2), 0.0) / 2.0)))


@dataclasses.dataclass(frozen=True)
class Adequacy:
    """The goodness-of-fit test of [`adequacy`][].

    **Fields:** `chi2`; `dof` (residuals minus fitted parameters); `p_value`; `explained`
    (p-value ≥ `alpha`; False when dof ≤ 0, where nothing can be tested); `unexplained`,
    a list of `{"record", "feature", "z"}`, largest |z| first; `alpha`; `patterns`,
    plain-language descriptions of patterns across records ([`line_pattern`][]);
    `features`, the names of the features judged; `reason`, a sentence that replaces the
    verdict (why nothing could be judged, or a unit error); `failed`, the records whose
    simulation failed (then `status` is `failed` and there is no χ²). `status` (property):
    `explained`, `not explained`, `cannot judge` (dof ≤ 0: never explained) or `failed`.
    """

    chi2: float
    dof: int
    p_value: float
    explained: bool
    unexplained: list
    alpha: float = ALPHA
    patterns: tuple = ()
    features: tuple = ()
    reason: str = ""
    failed: tuple = ()

    @property
    def status(self) -> str:
        """`failed` (a simulation failed: nothing to compare), `cannot judge` (zero degrees
        of freedom, or too short a record), `explained` or `not explained`."""
        if self.failed:
            return "failed"
        if self.dof <= 0:
            return "cannot judge"
        return "explained" if self.explained else "not explained"

    @property
    def reduced_chi2(self) -> float:
        return self.chi2 / self.dof if self.dof > 0 else float("nan")

    @property
    def inflation(self) -> float:
        """The factor by which to inflate uncertainties: $\\sqrt{\\max(1, \\chi^2/\\nu)}$
        (infinite when nothing is left to test)."""
        return float(np.sqrt(max(1.0, self.reduced_chi2))) if self.dof > 0 else float("inf")

    def to_dict(self) -> dict:
        """The `adequacy` object of `calibration.json` and `diagnosis.json`."""
        return {
            "chi2": self.chi2,
            "dof": self.dof,
            "p_value": self.p_value,
            "explained": self.explained,
            "status": self.status,
            "features": list(self.features),
            "failed_records": list(self.failed),
            "unexplained": [dict(u) for u in self.unexplained],
        }

    @property
    def verdict(self) -> str:
        """Plain language: whether the data are explained, and if not, where and how."""
        if self.failed:
            return (
                "the model cannot be judged: its simulation failed or left the bounded "
                "regime for record(s) " + ", ".join(repr(n) for n in self.failed)
            )
        if self.reason:
            return self.reason
        stat = f"chi2 = {self.chi2:.4g} on {self.dof} degrees of freedom"
        if self.dof <= 0:
            return (
                f"the fit cannot be tested: {stat} (as many parameters as residuals); "
                f"add records or features"
            )
        if self.explained:
            return (
                f"the data are explained within their noise: {stat}, "
                f"p = {self.p_value:.3g} >= {self.alpha:g}{self._judged()}"
            )
        where = _describe(self.unexplained)
        parts = [where] if where else []
        parts += list(self.patterns)
        how = "; ".join(parts) if parts else "the misfit is spread over all residuals"
        return (
            f"the library does not explain these data: {stat} (reduced chi2 "
            f"{self.reduced_chi2:.3g}, p = {self.p_value:.2g} < {self.alpha:g}); {how}"
            f"{self._judged()}"
        )

    def _judged(self) -> str:
        return f" (features judged: {', '.join(self.features)})" if self.features else ""


def _describe(unexplained) -> str:
    """Group unexplained residuals by feature: 'harmonic_3 in 3 records (z = +12, ...)'."""
    if not unexplained:
        return ""
    by = {}
    for u in unexplained:
        by.setdefault(u["feature"], []).append(u)
    out = []
    for feat, us in by.items():
        zs = ", ".join(f"{u['z']:+.3g}" for u in us[:4]) + (", ..." if len(us) > 4 else "")
        n = len(us)
        rec = f"record {us[0]['record']!r}" if n == 1 else f"{n} records"
        same = n > 1 and len({np.sign(u["z"]) for u in us}) == 1
        out.append(f"{feat} off in {rec} (z = {zs}{', all of one sign' if same else ''})")
    return "; ".join(out)


def adequacy(z, features, records, n_params: int, alpha: float = ALPHA, patterns=(), judged=None):
    """Test a fit against the noise scale of its data.

    **Arguments:**

    - `z`: z-scored residuals $r_i/\\sigma_i$ (dimensionless), any shape, flattened.
    - `features`, `records`: a label for each residual (the feature's name, the record's
      name), the same length as `z`.
    - `n_params`: the number of fitted parameters.
    - `alpha`: the significance level (default `ALPHA` = 0.01).
    - `patterns`: plain-language descriptions to add to the verdict when the data are not
      explained (e.g. [`line_pattern`][]'s).
    - `judged`: the names of the features judged, for the verdict (None: those of
      `features`, in order).

    **Returns:** an [`Adequacy`][]; the sign of each z is reported as given.
    """
    z = np.asarray(z, dtype=float).ravel()
    features, records = list(features), list(records)
    if len(features) != z.size or len(records) != z.size:
        raise ValueError(
            f"adequacy: {z.size} residuals but {len(features)} feature and {len(records)} "
            f"record labels"
        )
    if not np.all(np.isfinite(z)):
        raise ValueError("adequacy: non-finite residuals (a failed simulation?)")
    n = z.size
    dof = int(n - n_params)
    chi2 = float(np.sum(z**2))
    p = chi2_sf(chi2, dof)
    explained = bool(dof > 0 and p >= alpha)
    order = np.argsort(-np.abs(z))
    flagged = set()
    if dof > 0 and not explained:
        rest, k = chi2, dof
        for i in order:
            if k - 1 <= 0 or chi2_sf(rest, k) >= alpha:
                break
            flagged.add(int(i))
            rest, k = rest - z[i] ** 2, k - 1
    # Šidák level: the |z| that n independent N(0, 1) residuals exceed with probability alpha.
    z_crit = float(-ndtri(0.5 * (1 - (1 - alpha) ** (1.0 / max(n, 1)))))
    flagged |= {int(i) for i in np.nonzero(np.abs(z) > z_crit)[0]}
    unexplained = [
        {"record": records[i], "feature": features[i], "z": float(z[i])}
        for i in order
        if int(i) in flagged
    ]
    return Adequacy(
        chi2=chi2,
        dof=dof,
        p_value=p,
        explained=explained,
        unexplained=unexplained,
        alpha=alpha,
        patterns=tuple(patterns),
        features=tuple(dict.fromkeys(features)) if judged is None else tuple(judged),
    )


def line_pattern(lines, U, rel_tol=0.03, names=None) -> str | None:
    """Describe an extra spectral line common to every record, and how it moves with U.

    **Arguments:** `lines`, per record the list of [`feh_jax.extra_lines`][] entries
    (`{"frequency_Hz", "amplitude_m"}`); `U`, the records' flow speeds (m/s); `rel_tol`,
    the relative frequency tolerance for "the same line".

    A line at the same frequency in every record is told from vortex shedding, whose
    frequency $f = St\\,U/D$ scales with U, by which of $\\log f$ and $\\log(f/U)$ varies
    less across the records.

    **Returns:** a sentence per common line, such as "an extra line at 5.0 Hz in every
    record, which does not scale with U as shedding would", joined by "; "; or None when no
    line is common to all records.
    """
    U = np.asarray(U, dtype=float)
    if len(lines) == 0 or len(lines) != U.size or not all(lines):
        return None
    found = []
    for first in lines[0]:
        f0 = first["frequency_Hz"]
        picks = []
        for k, rec in enumerate(lines):
            fs = np.array([ln["frequency_Hz"] for ln in rec])
            # Same line: constant frequency, or a frequency scaling with U as shedding does.
            for target in (f0, f0 * U[k] / U[0]):
                j = int(np.argmin(np.abs(fs - target)))
                if abs(fs[j] - target) <= rel_tol * target:
                    picks.append(fs[j])
                    break
            else:
                break
        if len(picks) == len(lines):
            found.append(_one_line(np.array(picks), U, rel_tol))
    return "; ".join(found) if found else None


def _one_line(common, U, rel_tol):
    every = "in every record" if len(common) > 1 else "in the record"
    at = (
        f"at {common[0]:.3g} Hz"
        if np.ptp(common) <= rel_tol * common.mean()
        else f"at {common.min():.3g}-{common.max():.3g} Hz"
    )
    if np.ptp(U) <= 1e-9 * U.mean():
        return f"an extra line {at} {every}; at one flow speed, whether it scales with U is unknown"
    if np.std(np.log(common)) <= np.std(np.log(common / U)):
        return f"an extra line {at} {every}, which does not scale with U as shedding would"
    return f"an extra line {at} {every}, which scales with U as vortex shedding does"
