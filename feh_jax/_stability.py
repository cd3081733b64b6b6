"""Linear stability of the rest position: eigenvalues, margins, bifurcations, critical speeds.

The Jacobian of the vector field at rest ([`rest_jacobian`][feh_jax._model.rest_jacobian], `jax.jacfwd`) gives
the eigenvalues at each speed: an eigenvalue with a positive real part means motion grows
from rest (the onset velocity is where a complex pair crosses into the right half plane, a
Hopf point); a negative eigenvalue of the static stiffness
$S = -\\partial\\ddot{\\mathbf A}/\\partial\\mathbf A$ means static divergence (the divergence
velocity is where it crosses zero).

With a piezoelectric patch in open circuit the charge $C_pV - \\boldsymbol\\theta\\cdot\\mathbf A$
is conserved, and the static stiffness is the open-circuit one,
$\\mathbf K + \\boldsymbol\\theta\\boldsymbol\\theta^T/C_p$ ([`feh_jax.Electrical`][]): every
margin here (`rest_margins`) is taken on the Jacobian reduced to zero charge, so the
sweep's lane status, [`static_divergence`][] and [`rest_bifurcations`][] agree.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ._compile import exported, float_array
from ._defaults import OLD_ORDER, table_in_order
from ._force_table import ForceTable
from ._model import Harvester, rest_jacobian

__all__ = [
    "rest_eigenvalues",
    "rest_margins",
    "critical_velocities",
    "rest_bifurcations",
    "static_divergence",
    "linear_frequency",
]


def rest_eigenvalues(model: Harvester, U, table: ForceTable | None = None):
    """Eigenvalues (1/s) of the Jacobian of the vector field at rest, at speed `U` (m/s).

    **Arguments:** `model` the [`Harvester`][]; `U` (m/s); `table` the [`ForceTable`][]
    (default: the embedded one).

    **Raises:** `TypeError` for the old order `(model, table, U)`.
    """
    table = table_in_order("rest_eigenvalues", model, U, table, old=OLD_ORDER)
    return jnp.linalg.eigvals(rest_jacobian(model, table, U)[0])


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


def _margins_of(model, J, modal):
    """(growth, static) of the rest Jacobian `J` (see [`rest_margins`][])."""
    n = model.n_modes
    if model.electrical is not None:
        J = _open_circuit_reduced(model, modal, J)
    growth = jnp.max(jnp.linalg.eigvals(J).real)
    # M S is symmetric for the conservative part; its eigenvalues' signs are S's.
    S = -J[n : 2 * n, :n]
    static = -jnp.min(jnp.linalg.eigvals(modal.M @ S).real)
    return growth, static


def rest_margins(model: Harvester, table: ForceTable, U):
    """The rest position's two margins at speed `U` (m/s), traceable.

    `growth`: the largest real part of the rest eigenvalues (1/s; > 0: motion grows from
    rest). `static`: minus the smallest eigenvalue of $\\mathbf M S$, the static stiffness
    $S = -\\partial\\ddot{\\mathbf A}/\\partial\\mathbf A$ of the rest Jacobian (> 0: static
    divergence). With a patch in open circuit both are those of the Jacobian at zero charge
    (the open-circuit stiffening $\\boldsymbol\\theta\\boldsymbol\\theta^T/C_p$ included).

    **Returns:** `(growth, static)`.
    """
    J, modal = rest_jacobian(model, table, U)
    return _margins_of(model, J, modal)


_margins_program = exported(rest_margins)


def critical_velocities(model, U_min, U_max, table=None, *, n=401):
    """Onset (galloping from rest) and static-divergence velocities in `[U_min, U_max]`
    (m/s), from the rest branch's bifurcations ([`rest_bifurcations`][]).

    The onset is the first destabilising Hopf point: a complex pair crossing into the right
    half plane. A real eigenvalue turning positive (strong negative damping, or divergence)
    is not an onset of galloping.

    **Arguments:** `model` the [`Harvester`][]; `U_min`, `U_max` (m/s); `table` the
    [`ForceTable`][] (default: the embedded one); `n` the scan's points.

    **Returns:** `{"onset_velocity", "divergence_velocity", "onset_below_range",
    "crossings"}`: the velocities (`None` where no crossing lies in the range),
    `onset_below_range` True when the rest position already has a growing mode at `U_min`,
    and `crossings` every rest bifurcation `{type, U, direction}`, in increasing U.

    **Raises:** `TypeError` for the old order `(model, table, U_min, U_max)`.
    """
    args = "U_min, U_max"
    table = table_in_order("critical_velocities", model, U_min, table, args=args, old=OLD_ORDER)
    bifs = rest_bifurcations(model, U_min, U_max, table, n=n)
    hopf = [b["p"] for b in bifs if b["type"] == "hopf" and b["direction"] == "destabilising"]
    div = [b["p"] for b in bifs if b["type"] == "divergence" and b["direction"] == "destabilising"]
    g0 = float(_margins_program(model, table, float_array(U_min))[0])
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
    _, static = _margins_of(m, J, modal)
    return n_unstable, static, J


@exported
def _rest_scan(model, table, param, ps, U):
    """[`_rest_counts`][] at every `ps` in one vmap (module-level with traced `ps` and `U`:
    repeated scans and refinements of one model structure compile once)."""
    return jax.vmap(lambda p: _rest_counts(model, table, param, p, U))(ps)


class _RestScan:
    """The host side of [`rest_bifurcations`][]: scans of `n` points, and the refinement
    of a bracket by rescanning it."""

    def __init__(self, model, table, param, U, n):
        self.model, self.table, self.param, self.n = model, table, param, n
        self.U = None if U is None else float_array(U)

    def __call__(self, ps):
        """(unstable pairs, past divergence, rest Jacobians) at the points `ps`."""
        cnt, stat, J = _rest_scan(self.model, self.table, self.param, float_array(ps), self.U)
        return np.asarray(cnt), np.asarray(stat) > 0, np.asarray(J)

    def refine(self, lo, hi, which, side0):
        """The bracket's last point on `side0` and first past it, after five rescans:
        their midpoint, and the rest Jacobian there."""
        for _ in range(5):
            qs = np.linspace(lo, hi, self.n)
            v = self(qs)[which]
            k = int(np.argmax(v != side0))
            if k == 0:  # no change inside (it sits at lo to rounding)
                break
            lo, hi = qs[k - 1], qs[k]
        return 0.5 * (lo + hi), self(np.full(self.n, 0.5 * (lo + hi)))[2][0]


def _hopf_point(p, J, destabilising):
    """The Hopf record at `p` from the rest Jacobian `J` there, or None when the crossing is
    a complex pair meeting on the real axis (Re > 0 on both sides): not a Hopf point."""
    lam, vec = np.linalg.eig(J)
    k = int(np.argmin(np.abs(lam.real) + 1e9 * (lam.imag <= 0)))
    if not (lam[k].imag > 1e-6 * np.abs(lam).max() and abs(lam[k].real) < 1e-6 * abs(lam[k])):
        return None
    return {
        "type": "hopf",
        "p": float(p),
        "direction": "destabilising" if destabilising else "restabilising",
        "omega_rad_s": float(lam[k].imag),
        "eigenvector": vec[:, k],
    }


def rest_bifurcations(model, p_min, p_max, table=None, *, param="U", U=None, n=401):
    """Bifurcations of the rest position between `p_min` and `p_max`: Hopf points (a complex
    pair of the rest Jacobian crossing the imaginary axis) and static divergence (an
    eigenvalue of the static stiffness crossing zero, `rest_margins`). Each crossing of
    the `n`-point scan is refined by rescanning its bracket with `n` points, five times (to
    about $(p_{max}-p_{min})/n^6$), so every call reuses one compiled program.

    **Arguments:** `model` the [`Harvester`][]; `p_min`, `p_max` the range; `table` the
    [`ForceTable`][] (default: the embedded one); `param` "U" (m/s) or a params.json path
    (then `U` is the fixed speed); `n` the scan's points.

    **Returns:** a list, in increasing `p`, of `{"type": "hopf" | "divergence", "p",
    "direction": "destabilising" | "restabilising", "omega_rad_s" (Hopf only),
    "eigenvector" (Hopf only, complex state vector)}`.

    **Raises:** `TypeError` for the old order `(model, table, p_min, p_max)`.
    """
    args = "p_min, p_max"
    table = table_in_order("rest_bifurcations", model, p_min, table, args=args, old=OLD_ORDER)
    scan = _RestScan(model, table, param, U, n)
    ps = np.linspace(p_min, p_max, n)
    cnt, stat, _ = scan(ps)
    out = []
    for i in range(n - 1):
        if cnt[i] != cnt[i + 1]:
            p, J = scan.refine(ps[i], ps[i + 1], 0, cnt[i])
            hopf = _hopf_point(p, J, cnt[i + 1] > cnt[i])
            if hopf is not None:
                out.append(hopf)
        if stat[i] != stat[i + 1]:
            p, _ = scan.refine(ps[i], ps[i + 1], 1, stat[i])
            direction = "destabilising" if stat[i + 1] else "restabilising"
            out.append({"type": "divergence", "p": float(p), "direction": direction})
    return sorted(out, key=lambda b: b["p"])


def static_divergence(model, U, table=None) -> dict:
    """The static-divergence speed seen from speed `U` (m/s).

    The smallest eigenvalue $s(U)$ of $\\mathbf M S$ (the static stiffness of the rest
    Jacobian, `rest_margins`) falls from its still-water value $s(0)$ as the fluid's
    stiffness terms, all proportional to $U^2$ (Eq. 14's $\\kappa$ and the table's dynamic
    pressure), grow. A secant in $U^2$ finds $s(U_{div}) = 0$; it is exact in one step for
    pure $U^2$ scaling (the default: 0.6608 m/s, as the sweep finds).

    **Arguments:** `model` the [`Harvester`][]; `U` (m/s); `table` the [`ForceTable`][]
    (default: the embedded one).

    **Returns:** `{"velocity": U_div or None (no divergence: the fluid stiffens),
    "stiffness_fraction": s(U)/s(0), "past": s(U) <= 0}`.

    **Raises:** `TypeError` for the old order `(model, table, U)`.
    """
    table = table_in_order("static_divergence", model, U, table, old=OLD_ORDER)
    U = float(U)
    s = lambda u: -float(_margins_program(model, table, float_array(u))[1])  # noqa: E731
    s0, sU = s(1e-6 * U), s(U)
    frac = sU / s0
    if frac >= 1.0:
        return {"velocity": None, "stiffness_fraction": frac, "past": False}
    u2_a, s_a, u2_b, s_b = 0.0, s0, U * U, sU
    for _ in range(4):
        u2 = u2_b - s_b * (u2_b - u2_a) / (s_b - s_a)
        if not (np.isfinite(u2) and u2 > 0):
            break
        s_new = s(np.sqrt(u2))
        u2_a, s_a, u2_b, s_b = u2_b, s_b, u2, s_new
        if abs(s_new) < 1e-9 * abs(s0):
            break
    return {"velocity": float(np.sqrt(u2_b)), "stiffness_fraction": frac, "past": sU <= 0}


def linear_frequency(model, U, table=None):
    """The model's linear frequency (Hz) at `U` (m/s): the damped frequency of the rest
    eigenvalues' oscillating pair, else the undamped one from the static stiffness; None
    when the rest position is statically divergent.

    **Arguments:** `model` the [`Harvester`][]; `U` (m/s); `table` the [`ForceTable`][]
    (default: the embedded one).

    **Raises:** `TypeError` for the old order `(model, table, U)`.
    """
    table = table_in_order("linear_frequency", model, U, table, old=OLD_ORDER)
    J, _ = rest_jacobian(model, table, float_array(U))
    J = np.asarray(J)
    n = model.n_modes
    ev = np.linalg.eigvals(J)
    osc = ev[np.abs(ev.imag) > 1e-9]
    if osc.size:
        return float(np.abs(osc.imag).min() / (2 * np.pi))
    s = np.linalg.eigvals(-J[n : 2 * n, :n]).real
    return float(np.sqrt(s.min()) / (2 * np.pi)) if s.min() > 0 else None
