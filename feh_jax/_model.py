"""The harvester model and its modal equation (Eq. 12 with Eq. 14), in one place.

$N$-mode Galerkin reduction of Eq. 4 with $w(x,t) = \\sum_i A_i(t) z_i(x)$ (Eq. 11):

$$\\mathbf M\\ddot{\\mathbf A} + \\mathbf K\\mathbf A = \\mathbf z(L)\\,F_t + \\sum_e\\mathbf Q_e,$$

$M_{ij} = \\rho S(z_i,z_j) + m\\,z_i(L)z_j(L)$, $K_{ij} = \\rho S\\,\\omega_{i0}^2(z_i,z_j)$, and
$\\mathbf Q_e$ the named effects (the paper's `axial_tip_force`,
$-F_l(z_i, z_j'')A_j$, among them). For $N=1$, dividing by $\\zeta = M_{11}
= \\rho S(1+\\chi)\\mathcal N_{11}$ gives Eq. 12 term by term, with
$\\omega_{10}^2/(1+\\chi) = K_{11}/M_{11}$.
"""

from __future__ import annotations

import dataclasses
import difflib
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._beam import Beam, _as_float, _size, modal_constants
from ._coefficient import Coefficient, coefficient_info
from ._effects import _REGISTRY, AbstractEffect
from ._forcing import SIGN_WIDTH, quasi_steady_force
from ._piezo import Electrical, coupling_vector

__all__ = [
    "VibrationInducer",
    "Fluid",
    "Harvester",
    "Modal",
    "ModalState",
    "vector_field",
    "observe",
    "rest_jacobian",
    "divergence_beta",
]


class VibrationInducer(eqx.Module):
    """The C-shaped VI at the tip.

    **Fields:** `m` mass (kg); `D` diameter of the semitubular wings (m); `span` total span of
    the two wings (m).
    """

    m: jnp.ndarray = eqx.field(converter=_as_float)
    D: jnp.ndarray = eqx.field(converter=_as_float, default=0.016)
    span: jnp.ndarray = eqx.field(converter=_as_float, default=0.05)
    # The mass may be zero (a massless VI) but never negative; the sizes are > 0.
    meta: ClassVar[dict] = {
        "m": Coefficient(transform="log", sign=1, bounds=(0.0, 1.0), limits=(0.0, 1e3), unit="kg"),
        "D": _size(1e-6, 1e2, "m"),
        "span": _size(1e-6, 1e2, "m"),
    }


class Fluid(eqx.Module):
    """The fluid. **Fields:** `rho_f` density (kg/m^3)."""

    rho_f: jnp.ndarray = eqx.field(converter=_as_float, default=1000.0)
    # From a rarefied gas to mercury (13,500 kg/m^3) with room to spare.
    meta: ClassVar[dict] = {"rho_f": _size(1e-3, 1e5, "kg/m^3")}


class Modal(eqx.Module):
    """Dimensional modal matrices of a [`Harvester`][], computed once per solve.

    **Fields:** `z_tip` $z_i(L)$; `dz_tip` $z_i'(L)$ (1/m); `M` mass matrix (kg);
    `Minv`; `K` stiffness matrix (N/m); `N12` $(z_i, z_j'')$ (1/m); `omega10` (rad/s);
    `chi` (Eq. 13); `zeta` $=\\rho S(1+\\chi)\\mathcal N_{11}$ (kg); `rhoS` (kg/m);
    `rho_f` (kg/m^3); `D` (m); `m_tip` (kg); `theta` the piezoelectric coupling
    $\\theta_i = \\Gamma[z_i'(x_2) - z_i'(x_1)]$ (C/m), or None without an `electrical` block.
    """

    z_tip: jnp.ndarray
    dz_tip: jnp.ndarray
    M: jnp.ndarray
    Minv: jnp.ndarray
    K: jnp.ndarray
    N12: jnp.ndarray
    omega10: jnp.ndarray
    chi: jnp.ndarray
    zeta: jnp.ndarray
    rhoS: jnp.ndarray
    rho_f: jnp.ndarray
    D: jnp.ndarray
    m_tip: jnp.ndarray
    theta: jnp.ndarray | None = None


class ModalState(eqx.Module):
    """What an effect may read at one instant: the state, tip kinematics and the forcing.

    **Fields:** `t` (s); `A`, `Adot` modal amplitudes (m, m/s); `w_tip`, `dw_tip`, `slope_tip`
    ($w_L$ m, $\\dot w_L$ m/s, $w_L'$); `U` (m/s); `F_l`, `F_t` (N); `modal`, the [`Modal`][].
    """

    t: jnp.ndarray
    A: jnp.ndarray
    Adot: jnp.ndarray
    w_tip: jnp.ndarray
    dw_tip: jnp.ndarray
    slope_tip: jnp.ndarray
    U: jnp.ndarray
    F_l: jnp.ndarray
    F_t: jnp.ndarray
    modal: Modal


# The most modes a params.json may ask for. The solver is explicit, so its step follows the
# highest mode's period, (lambda_N/lambda_1)^2 shorter than the first's: 250 times at N = 10,
# 4,500 at N = 40 (a 45-s run that had not ended after 15 minutes). The fluid-beam closure
# (Eq. 14) is leading-order, so the higher modes add resolution, not accuracy, long before.
MAX_MODES = 10


class Harvester(eqx.Module):
    """A cantilever FEH: beam, VI, fluid, the named effects and the number of modes.

    The paper's model is `effects = (AxialTipForce(), FluidBeamVelocity(gamma),
    FluidBeamPosition(beta))`; `effects = ()` is the VI-only base model.

    **Fields:** `beam` ([`Beam`][]); `vi` ([`VibrationInducer`][]); `fluid` ([`Fluid`][]);
    `effects` (tuple of [`AbstractEffect`][], at most one of each name); `n_modes` (static);
    `sign_width` (static), the width $\\varepsilon$ (rad) of the smooth sgn of Eq. 9;
    `electrical` ([`Electrical`][] or None): the piezoelectric patch and its load, which adds
    the voltage as the last state (see `feh_jax/_piezo.py`); None is the mechanical model.
    """

    beam: Beam
    vi: VibrationInducer
    fluid: Fluid = Fluid()
    effects: tuple[AbstractEffect, ...] = ()
    electrical: Electrical | None = None
    n_modes: int = eqx.field(static=True, default=1)
    sign_width: float = eqx.field(static=True, default=SIGN_WIDTH)

    def __check_init__(self):
        if int(self.n_modes) != self.n_modes or self.n_modes < 1:
            raise ValueError(f"n_modes must be a positive integer, got {self.n_modes!r}")
        names = [e.name for e in self.effects]
        if len(set(names)) != len(names):
            raise ValueError(f"each effect may appear once, got {names}")
        for e in self.effects:
            if not isinstance(e, AbstractEffect):
                raise ValueError(
                    f"effects must be AbstractEffect instances, got {type(e).__name__}"
                )
        if self.electrical is not None and not isinstance(self.electrical, Electrical):
            raise ValueError(
                f"electrical must be an Electrical or None, got {type(self.electrical).__name__}"
            )

    @property
    def n_state(self) -> int:
        """Length of the ODE state: $2N$, plus one (the voltage) with an `electrical` block."""
        return 2 * self.n_modes + (self.electrical is not None)

    # ------------------------------------------------------------ effects
    @property
    def effect_names(self) -> tuple[str, ...]:
        return tuple(e.name for e in self.effects)

    def effect(self, name: str) -> AbstractEffect:
        for e in self.effects:
            if e.name == name:
                return e
        raise KeyError(f"model has no effect {name!r}; it has {list(self.effect_names)}")

    def with_effect(self, effect: AbstractEffect) -> Harvester:
        """A copy with `effect` added, or replacing the effect of the same name."""
        rest = tuple(e for e in self.effects if e.name != effect.name)
        return eqx.tree_at(lambda h: h.effects, self, rest + (effect,))

    def with_electrical(self, electrical: Electrical | None) -> Harvester:
        """A copy with the piezoelectric patch and load `electrical` (None: mechanical)."""
        return eqx.tree_at(lambda h: h.electrical, self, electrical, is_leaf=lambda x: x is None)

    def without_effect(self, name: str) -> Harvester:
        return eqx.tree_at(
            lambda h: h.effects, self, tuple(e for e in self.effects if e.name != name)
        )

    # ------------------------------------------------------------ parameters by path
    def _locate(self, path: str):
        """The accessor of `path` (a params.json path such as `effects.cubic_stiffness.k3`)."""
        if not isinstance(path, str) or not path:
            raise TypeError(f"a parameter path must be a non-empty string, got {path!r}")
        parts = path.split(".")
        getters = []
        node = self
        for i, part in enumerate(parts):
            where = ".".join(parts[: i + 1])
            if isinstance(node, tuple):
                names = [getattr(e, "name", None) for e in node]
                if part not in names:
                    raise ValueError(_unknown(where, part, names))
                idx = names.index(part)
                getters.append(lambda x, idx=idx: x[idx])
                node = node[idx]
                continue
            if node is None:
                raise ValueError(f"unknown parameter path {where!r}: the model has no such block")
            fields = [
                f.name for f in dataclasses.fields(node) if not f.metadata.get("static", False)
            ]
            if part not in fields:
                raise ValueError(_unknown(where, part, fields))
            getters.append(lambda x, part=part: getattr(x, part))
            node = getattr(node, part)
        if isinstance(node, eqx.Module | tuple):
            raise ValueError(f"{path!r} names a block, not a parameter")

        def get(h):
            for g in getters:
                h = g(h)
            return h

        return get

    def get(self, path: str) -> jnp.ndarray:
        """The value of one parameter by its params.json path, e.g. `beam.L`, `vi.m`,
        `effects.cubic_stiffness.k3` (SI units).

        **Raises:** `ValueError` naming the closest valid path for an unknown one.
        """
        return self._locate(path)(self)

    def set(self, path: str, value) -> Harvester:
        """A copy with the parameter at `path` replaced by `value` (SI units); traceable,
        so grad and vmap see `value`."""
        return eqx.tree_at(self._locate(path), self, _as_float(value))

    def info(self, path: str) -> Coefficient:
        """The [`Coefficient`][] declared for the parameter at `path` by the class that owns
        it (an effect, the VI, the beam, the fluid), or the defaults."""
        self._locate(path)
        *head, key = path.split(".")
        if head[:1] == ["effects"]:
            return coefficient_info(type(self.effect(head[1])), key)
        node = self
        for part in head:
            node = getattr(node, part)
        return coefficient_info(node, key)

    def resolve(self, key: str) -> str:
        """The params.json path of `key`: a path (`vi.m`), or a coefficient's bare name
        (`gamma`, `k3`) when exactly one parameter of the model has it.

        **Raises:** `ValueError`: unknown (naming the library effect it belongs to, when the
        model lacks that effect) or ambiguous.
        """
        if not isinstance(key, str):
            raise TypeError(f"a parameter name must be a string, got {key!r}")
        paths = self.parameter_paths()
        if key in paths:
            return key
        hits = [p for p in paths if p.rsplit(".", 1)[-1] == key]
        if len(hits) == 1:
            return hits[0]
        if len(hits) > 1:
            raise ValueError(f"{key!r} is ambiguous: {hits}; give the full path")
        owners = [n for n, c in _REGISTRY.items() if key in c.coefficients]
        if owners:
            raise ValueError(
                f"parameter {key!r} belongs to effect {owners[0]!r}, which the model lacks"
            )
        close = difflib.get_close_matches(key, list(paths), n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ValueError(f"no parameter {key!r} in the model{hint}")

    def parameter_paths(self) -> tuple[str, ...]:
        """Every parameter path of this model, in params.json order."""
        out = []

        def walk(node, prefix):
            if isinstance(node, tuple):
                for e in node:
                    walk(e, f"{prefix}{e.name}.")
                return
            for f in dataclasses.fields(node):
                if f.metadata.get("static", False):
                    continue
                v = getattr(node, f.name)
                if v is None:
                    continue
                if isinstance(v, eqx.Module | tuple):
                    walk(v, f"{prefix}{f.name}.")
                else:
                    out.append(prefix + f.name)

        walk(self, "")
        return tuple(out)

    # ------------------------------------------------------------ modal data
    def modal(self) -> Modal:
        """The modal matrices (Eq. 13 and its $N$-mode generalisation)."""
        c = modal_constants(self.n_modes)
        L, rhoS = self.beam.L, self.beam.rhoS
        z = jnp.asarray(c.z_tip)
        m_tip = self.vi.m + sum((e.tip_mass() for e in self.effects), 0.0)
        M = rhoS * L * jnp.asarray(c.n11) + m_tip * jnp.outer(z, z)
        omega = self.beam.omega(self.n_modes)
        K = rhoS * L * jnp.asarray(c.n11) * omega[None, :] ** 2
        chi = m_tip * z[0] ** 2 / (rhoS * L * c.n11[0, 0])
        zeta = rhoS * (1.0 + chi) * L * c.n11[0, 0]
        el = self.electrical
        theta = None if el is None else coupling_vector(el, L, self.n_modes)
        return Modal(
            z_tip=z,
            dz_tip=jnp.asarray(c.dz_tip) / L,
            M=M,
            Minv=jnp.linalg.inv(M),
            K=K,
            N12=jnp.asarray(c.n12) / L,
            omega10=omega[0],
            chi=chi,
            zeta=zeta,
            rhoS=rhoS,
            rho_f=self.fluid.rho_f,
            D=self.vi.D,
            m_tip=m_tip,
            theta=theta,
        )

    def galerkin(self) -> dict:
        """Eq. 13 constants in SI: `beta1L`, `z1_L`, `dz1_L` (1/m), `N11` (m), `N12` (1/m),
        `chi`, `zeta` (kg), `omega10` (rad/s), and the linear frequency without fluid (rad/s)."""
        c = modal_constants(1)
        m = self.modal()
        return {
            "beta1L": float(c.lam[0]),
            "z1_L": float(c.z_tip[0]),
            "dz1_L": float(c.dz_tip[0] / self.beam.L),
            "N11": float(c.n11[0, 0] * self.beam.L),
            "N12": float(c.n12[0, 0] / self.beam.L),
            "chi": float(m.chi),
            "zeta": float(m.zeta),
            "omega10": float(m.omega10),
        }

    def check(self) -> Harvester:
        """Host-side validation of concrete values; raises `ValueError` naming the key."""
        self.beam.check()
        for name in ("m", "D", "span"):
            v = np.asarray(getattr(self.vi, name))
            if not np.all(np.isfinite(v)) or np.any(v < 0) or (name != "m" and np.any(v == 0)):
                raise ValueError(
                    f"vi.{name} must be finite and {'>= 0' if name == 'm' else '> 0'}, got {v}"
                )
        v = np.asarray(self.fluid.rho_f)
        if not np.all(np.isfinite(v)) or np.any(v <= 0):
            raise ValueError(f"fluid.rho_f must be finite and > 0, got {v}")
        for e in self.effects:
            e.check()
        if self.electrical is not None:
            self.electrical.check(np.asarray(self.beam.L))
        if np.any(np.asarray(self.modal().m_tip) < 0):
            raise ValueError("total tip mass (vi.m plus added_mass.m_a) must be >= 0")
        return self


def _unknown(where, part, options):
    close = difflib.get_close_matches(part, [str(o) for o in options], n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    return f"unknown parameter path {where!r}{hint} (valid here: {sorted(map(str, options))})"


def _state(model: Harvester, modal: Modal, table, interp, U, t, y) -> ModalState:
    n = model.n_modes
    A, Adot = y[:n], y[n : 2 * n]
    w_tip = modal.z_tip @ A
    dw_tip = modal.z_tip @ Adot
    slope_tip = modal.dz_tip @ A
    f = quasi_steady_force(table, interp, U, dw_tip, slope_tip, model.sign_width)
    return ModalState(
        t=t,
        A=A,
        Adot=Adot,
        w_tip=w_tip,
        dw_tip=dw_tip,
        slope_tip=slope_tip,
        U=U,
        F_l=f["F_l"],
        F_t=f["F_t"],
        modal=modal,
    ), f


def vector_field(t, y, args):
    """The modal ODE, $\\dot y = f(t, y, args)$ with $y = (\\mathbf A, \\dot{\\mathbf A})$.

    **Arguments:**

    - `t`: time (s).
    - `y`: state, shape `(2N,)`, modal amplitudes (m) then their rates (m/s); with an
      `electrical` block `(2N+1,)`, the patch voltage V (V) last.
    - `args`: `(model, modal, table, interp, U)`: the [`Harvester`][], its [`Modal`][], the
      [`ForceTable`][], its interpolant and $U_\\infty$ (m/s).

    **Returns:** $\\dot y$, shape of `y`. The electrical part is $-\\boldsymbol\\theta V$ on
    the modes and $C_p\\dot V = \\boldsymbol\\theta\\cdot\\dot{\\mathbf A} - V/R$
    (Erturk & Inman 2009, Eqs. 20-21).
    """
    model, modal, table, interp, U = args
    s, _ = _state(model, modal, table, interp, U, t, y)
    Q = modal.z_tip * s.F_t - modal.K @ s.A
    for e in model.effects:
        Q = Q + e.force(s)
    el = model.electrical
    if el is None:
        return jnp.concatenate([s.Adot, modal.Minv @ Q])
    V = y[2 * model.n_modes]
    Q = Q - modal.theta * V
    Vdot = (modal.theta @ s.Adot - el.G * V) / el.C_p
    return jnp.concatenate([s.Adot, modal.Minv @ Q, Vdot[None]])


def observe(model: Harvester, modal: Modal, table, interp, U, t, y) -> dict:
    """Outputs at one instant: tip kinematics, relative flow, forces and effect powers.

    **Returns:** a dict of scalars: `w` (m), `dw` (m/s), `slope`, `rotation` (rad),
    `alpha_r` (rad), `U_r` (m/s), `F_l`, `F_t` (N), `P_f_to_VI` (W, Eq. 15) and
    `P_<effect>` (W) for each effect, the power $\\mathbf Q_e\\cdot\\dot{\\mathbf A}$; with an
    `electrical` block also `V` (V), `P_el` $= V^2/R$ (W, the power into the load, 0 in open
    circuit) and `P_electromechanical` $= -V\\boldsymbol\\theta\\cdot\\dot{\\mathbf A}$ (W, the
    power of the coupling on the beam).
    """
    s, f = _state(model, modal, table, interp, U, t, y)
    out = {
        "w": s.w_tip,
        "dw": s.dw_tip,
        "slope": s.slope_tip,
        "rotation": jnp.arctan(s.slope_tip),
        "alpha_r": f["alpha_r"],
        "U_r": f["U_r"],
        "F_l": s.F_l,
        "F_t": s.F_t,
        "P_f_to_VI": s.F_t * s.dw_tip,
    }
    for e in model.effects:
        out["P_" + e.name] = e.force(s) @ s.Adot
    if model.electrical is not None:
        V = y[2 * model.n_modes]
        out["V"] = V
        out["P_el"] = model.electrical.G * V**2
        out["P_electromechanical"] = -V * (modal.theta @ s.Adot)
    return out


def rest_jacobian(model: Harvester, table, U):
    """Jacobian of the vector field at rest, $\\partial f/\\partial y$ at $y = 0$, speed `U` (m/s).

    Shape `(n, n)` with `n = model.n_state`; its block `[N:2N, :N]` is $-S$, the static stiffness per unit modal mass
    ($-\\partial\\ddot{\\mathbf A}/\\partial\\mathbf A$, VI lift and axial force included).

    **Returns:** `(J, modal)`, the Jacobian and the [`Modal`][] it was built from.
    """
    modal = model.modal()
    args = (model, modal, table, table.interpolator(), jnp.asarray(U, dtype=float))
    J = jax.jacfwd(lambda y: vector_field(0.0, y, args))(jnp.zeros(model.n_state))
    return J, modal


def divergence_beta(model: Harvester, table, U) -> jnp.ndarray:
    """$\\beta_{div}$: the `fluid_beam_position` coefficient at which the rest position of
    `model` loses static stability at flow speed `U` (m/s).

    From the Jacobian of the vector field at rest with $\\beta = 0$: the static stiffness
    $S_0 = -\\partial\\ddot{\\mathbf A}/\\partial\\mathbf A$ (VI lift and axial force included),
    and $\\beta_{div}$ the smallest positive eigenvalue of $\\mathbf M S_0/(\\zeta\\kappa)$, with
    $\\kappa = \\rho_f U^2/(\\rho S)$. Differentiable in every parameter.
    """
    if "fluid_beam_position" in model.effect_names:
        model = model.set("effects.fluid_beam_position.beta", 0.0)
    n = model.n_modes
    Jac, modal = rest_jacobian(model, table, U)
    S0 = -Jac[n : 2 * n, :n]
    kappa = modal.rho_f * U**2 / modal.rhoS
    if n == 1:
        return S0[0, 0] / kappa
    ev = jnp.linalg.eigvals(modal.M @ S0 / modal.zeta).real
    return jnp.min(jnp.where(ev > 0, ev, jnp.inf)) / kappa
