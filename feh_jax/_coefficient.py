"""What the fitting code must know about one parameter, declared where the parameter lives.

Every block of a [`Harvester`][] (the beam, the VI, the fluid, each effect) may declare, per
field, a [`Coefficient`][] in its class-level `meta` dict. Calibration, diagnosis and
params.json validation read only these declarations: adding an effect means writing one
class. Fields without a declaration get the defaults (signed, scaled by the magnitude of
the start, either sign, no bounds), so a user's subclass of `AbstractEffect` works as is.
"""

from __future__ import annotations

import dataclasses
import math

__all__ = ["Coefficient", "coefficient_info"]

_TRANSFORMS = ("signed", "log", "softening")
# What a coefficient started from the residual spectral lines is: a line's frequency (Hz,
# the same at every U) or a Strouhal number (f D / U, a frequency scaling with U).
_LINES = (None, "Hz", "strouhal")


@dataclasses.dataclass(frozen=True)
class Coefficient:
    """How one parameter is fitted and judged.

    **Fields:**

    - `transform`: the optimiser's coordinate. `"signed"`: value = start + scale * x;
      `"log"`: value = start * exp(x), for a strictly positive parameter with a nonzero
      start; `"softening"`: the `fluid_beam_position` chart
      $\\beta = \\beta_{div}(1 - e^u)$ (see [`feh_jax.calibrate`][]).
    - `scale`: the typical magnitude (SI) of a signed coordinate that starts at zero (a
      nonzero start sets its own scale); `None`: 1. It sets only the conditioning: Levenberg-Marquardt
      is scaled by the diagonal of $J^TJ$.
    - `sign`: the sign a physical value can have: +1 (no negative damping, mass or drag),
      -1, or 0 (either).
    - `bounds`: `(low, high)`, the plausible range of a physical value (SI).
    - `positive`: the value must be > 0 to be a valid model (params.json validation).
    - `limits`: `(low, high)`, the broad physical range (SI) outside which loading refuses
      a value (params.json, the force table CSV, a campaign): far wider than `bounds`, it
      catches a wrong unit or a typed exponent (E = 1e300 Pa, L = 1e-30 m) before a solver
      spends minutes on it.
    - `unit`: the SI unit, for messages.
    - `lines`: `None`, or what the coefficient is when it sets a frequency: `"Hz"`, a
      line's frequency $f$ itself (the same at every U: a pump, a shaker), or
      `"strouhal"`, $f D/U$ (a line that scales with U, as vortex shedding's `St`). Such a
      coefficient has a narrow basin (a forcing a fraction of a percent off its line beats
      against it), so [`feh_jax.diagnose`][] starts it from the residual spectral lines of
      the records (each line read as the forcing itself or a combination tone
      $|f \\pm k f_0|$ with the limit cycle) and holds it while the effect's other
      coefficients fit first.
    """

    transform: str = "signed"
    scale: float | None = None
    sign: int = 0
    bounds: tuple = (-math.inf, math.inf)
    positive: bool = False
    limits: tuple = (-math.inf, math.inf)
    unit: str = ""
    lines: str | None = None

    def __post_init__(self):
        if self.transform not in _TRANSFORMS:
            raise ValueError(f"transform must be one of {_TRANSFORMS}, got {self.transform!r}")
        if self.sign not in (-1, 0, 1):
            raise ValueError(f"sign must be -1, 0 or +1, got {self.sign!r}")
        if self.lines not in _LINES:
            raise ValueError(f"lines must be one of {_LINES}, got {self.lines!r}")

    def typical(self, start: float) -> float:
        """The scale of the signed coordinate for a fit that starts at `start` (SI)."""
        if start != 0:
            return abs(float(start))
        return 1.0 if self.scale is None else float(self.scale)

    def admissible(self, value: float) -> bool:
        """The value has the physical sign (the bounds are not checked here)."""
        return self.sign == 0 or value * self.sign >= 0

    def plausible(self, value: float) -> bool:
        """The value lies within the declared bounds."""
        return self.bounds[0] <= value <= self.bounds[1]

    def check_limits(self, where: str, value: float) -> float:
        """`value`, or `ValueError` naming `where`, the value and the physical range when it
        lies outside `limits`."""
        lo, hi = self.limits
        if not lo <= value <= hi:
            u = f" {self.unit}" if self.unit else ""
            raise ValueError(
                f"{where} = {value:.6g}{u} lies outside its physical range [{lo:.6g}, {hi:.6g}]{u}"
            )
        return value


def coefficient_info(owner, name: str) -> Coefficient:
    """The [`Coefficient`][] that the class of `owner` declares for its field `name`, or the
    defaults."""
    meta = getattr(type(owner) if not isinstance(owner, type) else owner, "meta", None) or {}
    return meta.get(name, Coefficient())
