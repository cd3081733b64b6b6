"""Named optional effects: small terms added to the modal equation (Eq. 12).

The base model is the beam, the tip mass and the VI's quasi-steady transverse force $F_t$:
the "commonly employed approach" that the paper argues against. Every other term is an
effect with its own coefficients; zero coefficients mean the effect is absent.

An effect contributes a generalised force $Q$ (N, one entry per mode) to

$$\\mathbf M\\ddot{\\mathbf A} + \\mathbf K\\mathbf A = \\mathbf z(L)F_t + \\sum_e \\mathbf Q_e,$$

and may add tip mass. With one mode, dividing by $\\zeta = M_{11}$ gives the paper's Eq. 12
with Eq. 14. The table lists the term each effect adds to $\\ddot A$ for mode 1
($A = A_1$, normalised by $z_1(L)=2$):

| name | added to $\\ddot A$ | coefficients |
|---|---|---|
| `axial_tip_force` | $-(\\mathcal N_{12}/\\zeta)F_lA$ | none (paper) |
| `fluid_beam_velocity` | $+2\\gamma\\omega_{10}\\dot A$ | `gamma` (paper) |
| `fluid_beam_position` | $+\\beta\\rho_fU^2/(\\rho S)\\,A$ | `beta` (paper) |
| `structural_damping` | $-2\\zeta_s\\omega_1\\dot A$, $\\omega_1=\\omega_{10}/\\sqrt{1+\\chi}$ | `zeta_s` |
| `added_mass` | $m\\to m+m_a$ in $\\chi$, $\\zeta$ | `m_a` (kg) |
| `cubic_stiffness` | $-k_3A^3$ | `k3` (1/(m^2 s^2)) |
| `quadratic_damping` | $-c_q|\\dot A|\\dot A$ | `c_q` (1/m) |
| `lift_offset` | $+z_1(L)F_0/\\zeta$ | `F_0` (N) |
| `vortex_shedding` | $+z_1(L)F_v\\sin(2\\pi\\,St\\,U t/D)/\\zeta$ | `F_v` (N), `St` |

**More than one mode.** The fluid-beam and damping terms act as a distributed load
proportional to the local displacement or velocity; by orthogonality each mode then gets
the same per-mode term, scaled by $\\zeta$. The tip terms (cubic stiffness, quadratic
damping, offset, shedding) act through the tip displacement $w_L = \\sum_i A_i z_i(L)$ and are
projected with $z_i(L)$. The axial term is projected exactly, with $(z_i, z_j'')$.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp

from ._beam import _as_float
from ._coefficient import Coefficient, coefficient_info

__all__ = [
    "AbstractEffect",
    "AxialTipForce",
    "FluidBeamVelocity",
    "FluidBeamPosition",
    "StructuralDamping",
    "AddedMass",
    "CubicStiffness",
    "QuadraticDamping",
    "LiftOffset",
    "VortexShedding",
    "EFFECTS",
    "make_effect",
]

# Every effect class defined so far, the library's and the user's, by name: params.json
# can name a user's effect once its class exists.
_REGISTRY: dict[str, type] = {}


class AbstractEffect(eqx.Module):
    """One named term of the modal equation.

    Subclasses set `name` and `coefficients` (the params.json keys, in SI), declare one float
    field per coefficient, and implement `force(ctx)`, the generalised force (N) on each
    mode, where `ctx` is a [`feh_jax.ModalState`][] with the state, the tip kinematics and
    the modal matrices. Zero coefficients must mean the effect is absent: that is how the
    diagnosis switches a candidate off.

    Optional: `meta`, a `{coefficient: Coefficient}` dict (transform, typical scale,
    physical sign, plausible bounds; see [`Coefficient`][]), and `signature`, the sentence
    that says which part of the records the effect changes first (for the report).
    A user's subclass, in a script or a notebook, works everywhere a library effect does:
    simulate, sweep, calibrate, and `diagnose(..., candidates=[MyEffect(a=1e-3)])`.
    """

    name: ClassVar[str]
    coefficients: ClassVar[tuple[str, ...]] = ()
    meta: ClassVar[dict] = {}
    signature: ClassVar[str] = "a user-defined term"

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        name = cls.__dict__.get("name")
        if isinstance(name, str):
            _REGISTRY[name] = cls

    @classmethod
    def info(cls, key: str) -> Coefficient:
        """The [`Coefficient`][] declared for `key` (the defaults when none is)."""
        return coefficient_info(cls, key)

    def force(self, ctx):
        return jnp.zeros_like(ctx.A)

    def tip_mass(self):
        """Extra mass carried at the tip (kg); zero unless the effect adds mass."""
        return 0.0

    def values(self) -> dict:
        """The coefficients as a `{key: array}` dict."""
        return {k: getattr(self, k) for k in self.coefficients}

    def check(self):
        for k in self.coefficients:
            v = jnp.asarray(getattr(self, k))
            if not bool(jnp.all(jnp.isfinite(v))):
                raise ValueError(f"effects.{self.name}.{k} must be finite, got {v}")
        return self


class AxialTipForce(AbstractEffect):
    """Bending by the longitudinal tip force, $-F_l(z_i, z_j'')A_j$ (Eqs. 2-4, 12)."""

    name: ClassVar[str] = "axial_tip_force"
    signature: ClassVar[str] = "frequency (the axial tip force's bending stiffness)"

    def force(self, ctx):
        return -ctx.F_l * (ctx.modal.N12 @ ctx.A)


class FluidBeamVelocity(AbstractEffect):
    """Direct fluid action on the beam, velocity part: $+2\\gamma\\omega_{10}\\dot A$ (Eq. 14).

    `gamma` is dimensionless; positive values feed energy into the beam (Eq. 19).
    """

    name: ClassVar[str] = "fluid_beam_velocity"
    coefficients: ClassVar[tuple[str, ...]] = ("gamma",)
    meta: ClassVar[dict] = {"gamma": Coefficient(scale=0.05, bounds=(-0.5, 0.5))}
    signature: ClassVar[str] = "amplitude (energy input or removal proportional to velocity)"
    gamma: jnp.ndarray = eqx.field(converter=_as_float, default=0.0)

    def force(self, ctx):
        return ctx.modal.zeta * 2.0 * self.gamma * ctx.modal.omega10 * ctx.Adot


class FluidBeamPosition(AbstractEffect):
    """Direct fluid action on the beam, position part: $+\\beta\\rho_fU^2/(\\rho S)A$ (Eq. 14).

    `beta` is dimensionless; positive values soften the beam.
    """

    name: ClassVar[str] = "fluid_beam_position"
    coefficients: ClassVar[tuple[str, ...]] = ("beta",)
    meta: ClassVar[dict] = {"beta": Coefficient(transform="softening", bounds=(-10.0, 10.0))}
    signature: ClassVar[str] = "frequency falling with U as U^2 (a flow-induced negative stiffness)"
    beta: jnp.ndarray = eqx.field(converter=_as_float, default=0.0)

    def force(self, ctx):
        m = ctx.modal
        return m.zeta * self.beta * m.rho_f * ctx.U**2 / m.rhoS * ctx.A


class StructuralDamping(AbstractEffect):
    """Viscous structural damping, $-2\\zeta_s\\omega_1\\dot A$, $\\omega_1 = \\omega_{10}/\\sqrt{1+\\chi}$."""

    name: ClassVar[str] = "structural_damping"
    coefficients: ClassVar[tuple[str, ...]] = ("zeta_s",)
    meta: ClassVar[dict] = {"zeta_s": Coefficient(scale=0.01, sign=1, bounds=(0.0, 0.2))}
    signature: ClassVar[str] = "amplitude (a U-independent viscous damping)"
    zeta_s: jnp.ndarray = eqx.field(converter=_as_float, default=0.0)

    def force(self, ctx):
        m = ctx.modal
        return -m.zeta * 2.0 * self.zeta_s * m.omega10 / jnp.sqrt(1.0 + m.chi) * ctx.Adot


class AddedMass(AbstractEffect):
    """Hydrodynamic added mass carried by the VI: $m \\to m + m_a$ in $\\chi$ and $\\zeta$ (kg)."""

    name: ClassVar[str] = "added_mass"
    coefficients: ClassVar[tuple[str, ...]] = ("m_a",)
    meta: ClassVar[dict] = {
        "m_a": Coefficient(scale=1e-3, sign=1, bounds=(0.0, 0.05), limits=(-1e3, 1e3), unit="kg")
    }
    signature: ClassVar[str] = "frequency lowered by the same factor at every U"
    m_a: jnp.ndarray = eqx.field(converter=_as_float, default=0.0)

    def tip_mass(self):
        return self.m_a


def _tip_amplitude(ctx):
    """Tip motion expressed as an equivalent mode-1 amplitude, $w_L/z_1(L)$."""
    z1 = ctx.modal.z_tip[0]
    return ctx.w_tip / z1, ctx.dw_tip / z1


class CubicStiffness(AbstractEffect):
    """Cubic (Duffing) stiffness, $-k_3A^3$, acting through the tip; `k3` in 1/(m^2 s^2)."""

    name: ClassVar[str] = "cubic_stiffness"
    coefficients: ClassVar[tuple[str, ...]] = ("k3",)
    meta: ClassVar[dict] = {"k3": Coefficient(scale=1e6, bounds=(-1e9, 1e9))}
    signature: ClassVar[str] = "frequency depending on amplitude, 3rd harmonic"
    k3: jnp.ndarray = eqx.field(converter=_as_float, default=0.0)

    def force(self, ctx):
        a, _ = _tip_amplitude(ctx)
        m = ctx.modal
        return -m.zeta * self.k3 * a**3 * m.z_tip / m.z_tip[0]


class QuadraticDamping(AbstractEffect):
    """Quadratic (form-drag) damping, $-c_q|\\dot A|\\dot A$, through the tip; `c_q` in 1/m."""

    name: ClassVar[str] = "quadratic_damping"
    coefficients: ClassVar[tuple[str, ...]] = ("c_q",)
    meta: ClassVar[dict] = {"c_q": Coefficient(scale=10.0, sign=1, bounds=(0.0, 1e4))}
    signature: ClassVar[str] = "amplitude, growing with the velocity squared"
    c_q: jnp.ndarray = eqx.field(converter=_as_float, default=0.0)

    def force(self, ctx):
        _, da = _tip_amplitude(ctx)
        m = ctx.modal
        # |x| x has the derivative 2|x|, finite at 0 even with jnp.abs's zero subgradient.
        return -m.zeta * self.c_q * jnp.abs(da) * da * m.z_tip / m.z_tip[0]


# A tip force refused at load beyond a meganewton: a wrong unit, not a design.
_FORCE = (-1e6, 1e6)


class LiftOffset(AbstractEffect):
    """A constant transverse tip force $F_0$ (N): an asymmetric VI or a misaligned flow."""

    name: ClassVar[str] = "lift_offset"
    coefficients: ClassVar[tuple[str, ...]] = ("F_0",)
    meta: ClassVar[dict] = {
        "F_0": Coefficient(scale=1e-3, bounds=(-0.1, 0.1), limits=_FORCE, unit="N")
    }
    signature: ClassVar[str] = "a mean offset of the tip, 2nd harmonic"
    F_0: jnp.ndarray = eqx.field(converter=_as_float, default=0.0)

    def force(self, ctx):
        return self.F_0 * ctx.modal.z_tip


class VortexShedding(AbstractEffect):
    """Harmonic tip force from the VI's wake, $F_v\\sin(2\\pi\\,St\\,U t/D)$ (N; `St` dimensionless)."""

    name: ClassVar[str] = "vortex_shedding"
    coefficients: ClassVar[tuple[str, ...]] = ("F_v", "St")
    meta: ClassVar[dict] = {
        "F_v": Coefficient(scale=1e-3, bounds=(-1.0, 1.0), limits=_FORCE, unit="N"),
        "St": Coefficient(
            transform="log",
            sign=1,
            bounds=(0.05, 1.0),
            positive=True,
            limits=(1e-3, 10.0),
            lines="strouhal",
        ),
    }
    signature: ClassVar[str] = "an extra spectral line at St U / D"
    F_v: jnp.ndarray = eqx.field(converter=_as_float, default=0.0)
    St: jnp.ndarray = eqx.field(converter=_as_float, default=0.2)

    def force(self, ctx):
        phase = 2.0 * jnp.pi * self.St * ctx.U * ctx.t / ctx.modal.D
        return self.F_v * jnp.sin(phase) * ctx.modal.z_tip


EFFECTS: dict[str, type[AbstractEffect]] = {
    cls.name: cls
    for cls in (
        AxialTipForce,
        FluidBeamVelocity,
        FluidBeamPosition,
        StructuralDamping,
        AddedMass,
        CubicStiffness,
        QuadraticDamping,
        LiftOffset,
        VortexShedding,
    )
}


def make_effect(name: str, coefficients: dict | None = None) -> AbstractEffect:
    """Build an effect by its params.json name (a library effect, or a user's subclass of
    [`AbstractEffect`][] defined in this session), checking the coefficient keys.

    **Raises:** `ValueError` for an unknown name or an unknown or non-finite coefficient.
    """
    if name not in _REGISTRY:
        raise ValueError(f"unknown effect {name!r}; known effects: {sorted(_REGISTRY)}")
    cls = _REGISTRY[name]
    coefficients = dict(coefficients or {})
    unknown = set(coefficients) - set(cls.coefficients)
    if unknown:
        raise ValueError(
            f"effects.{name}: unknown coefficient(s) {sorted(unknown)}; "
            f"expected {list(cls.coefficients)}"
        )
    for k, v in coefficients.items():
        if isinstance(v, str):  # "2e-3" would pass float(): a params.json typo, refused
            raise ValueError(f"effects.{name}.{k} must be a number, not the string {v!r}")
        try:
            v = float(v)
        except (TypeError, ValueError):
            raise ValueError(f"effects.{name}.{k} must be a number, got {v!r}") from None
        if v != v or v in (float("inf"), float("-inf")):
            raise ValueError(f"effects.{name}.{k} must be finite, got {v}")
        coefficients[k] = cls.info(k).check_limits(f"effects.{name}.{k}", v)
    return cls(**coefficients)
