"""Pseudo-arclength continuation of periodic orbits, and their bifurcations.

The orbit of [`feh_jax.periodic_orbit`][] becomes a curve $z(s) = (y_0, T, p)(s)$ of
solutions of $F(z) = (\\varphi(y_0, T; p) - y_0,\\ c\\cdot y_0) = 0$ ($d+1$ equations in
$d+2$ unknowns). Each step predicts along the unit tangent $t$ (the null vector of
$\\partial F/\\partial z$, oriented by the previous one) and corrects by Newton on

$$F(z) = 0,\\qquad t\\cdot(z - z_i) = \\Delta s$$

(Keller's pseudo-arclength), in coordinates scaled to order one. The step grows by 1.3 after
a good step and halves after a failed one.

**Bifurcations of cycles** (Kuznetsov, *Elements of Applied Bifurcation Theory*, Ch. 7)
between consecutive points:

- `fold`: the tangent's $p$ component changes sign (a multiplier passes +1); refined by
  secant iterations on that component along the arclength;
- `period_doubling`: a real multiplier passes -1;
- `torus`: a complex pair crosses the unit circle (Neimark-Sacker);

both refined by secant iterations on the log-modulus of the crossing multiplier.

A branch can start from an orbit (for instance one seeded by a transient) or from a Hopf
point of the rest branch: either at a small fixed amplitude along the critical eigenvector
($y \\approx \\varepsilon\\,\\mathrm{Re}(v e^{i\\theta})$, $T \\approx 2\\pi/\\omega$), or from
the normal form ([`feh_jax.hopf_normal_form`][]: the first Lyapunov coefficient gives the side
of the Hopf point where the cycle lies and its amplitude $\\propto\\sqrt{|\\Delta p/l_1|}$).
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ._hopf import cycle_side, default_args, hopf_cycle
from ._jsonio import write_json
from ._orbit import _differentiable, flow_map, half_peak_to_peak, newton

__all__ = ["Branch", "continuation", "BIFURCATION_TYPES"]

BIFURCATION_TYPES = ("hopf", "fold", "period_doubling", "torus", "divergence")

# The trivial Floquet multiplier is exactly 1; further than this from it, the monodromy
# matrix of the fixed-step shooting map is too coarse to tell stability (measured on the
# Parkinson-Smith harvester at 64 steps per period: 1.81 at U = 0.703 m/s, where a spurious
# -7.1 became a "period doubling"; 4e-4 at 128 steps).
TRIVIAL_TOL = 1e-2
# Step control against branch jumping: the corrector may move at most this fraction of the
# step from the predictor, and successive tangents may turn by at most arccos of this.
_MAX_CORRECTION = 0.5
_MIN_COS_TURN = 0.9


@dataclasses.dataclass
class Branch:
    """A branch of periodic orbits, NumPy arrays along the arclength (`n` points).

    **Fields:** `s` arclength (scaled units); `p` the parameter; `T` period (s); `y0`
    `(n, d)` states at phase 0; `amplitude` half peak to peak of the observable, `fundamental`
    the amplitude of its fundamental (what a sweep calls `amplitude_m`); `multipliers`
    `(n, d)` (complex); `stable` (bool); `bifurcations` a list of dicts `{type, p,
    amplitude, index}` (`index`: the point after which it lies); `param` the parameter's
    name; `status` why the continuation stopped; `trivial_error` `(n,)` how far the
    multiplier nearest 1 lies from it (exactly 1 for the exact orbit: the error of the
    monodromy matrix), and `warnings` where it exceeds [`TRIVIAL_TOL`][] (there the stability
    and the crossings beside the point are not reliable: each crossing carries `reliable`,
    each point `reliable`); `warnings` also says when the branch stopped short of its range
    (`max_points` or `step_too_small`).
    """

    s: np.ndarray
    p: np.ndarray
    T: np.ndarray
    y0: np.ndarray
    amplitude: np.ndarray
    multipliers: np.ndarray
    stable: np.ndarray
    bifurcations: list
    param: str = "p"
    status: str = ""
    trivial_error: np.ndarray | None = None
    warnings: list = dataclasses.field(default_factory=list)
    fundamental: np.ndarray | None = None

    @property
    def frequency(self):
        return 1.0 / self.T

    @property
    def reliable(self) -> np.ndarray:
        """Per point: the trivial multiplier within [`TRIVIAL_TOL`][] of 1, so that its
        stability can be told (all True where `trivial_error` is unknown)."""
        if self.trivial_error is None:
            return np.ones(len(self.p), bool)
        return np.asarray(self.trivial_error) <= TRIVIAL_TOL

    @classmethod
    def empty(cls, param: str, status: str) -> Branch:
        """A branch without points: the continuation could not start (`status` says why)."""
        z = np.zeros(0)
        e = np.zeros((0, 0))
        return cls(z, z, z, e, z, e, z.astype(bool), [], param, status)

    def of_type(self, kind: str) -> list:
        return [b for b in self.bifurcations if b["type"] == kind]

    def to_dict(self, amplitude_key="amplitude", param_key=None, fundamental_key=None) -> dict:
        """The branch as a dict; with `fundamental_key` also `fundamental` under that key."""
        pk = param_key or self.param
        fund = {}
        if fundamental_key is not None and self.fundamental is not None:
            fund = {fundamental_key: [float(x) for x in self.fundamental]}
        return {
            pk: [float(x) for x in self.p],
            **fund,
            amplitude_key: [float(x) for x in self.amplitude],
            "frequency_Hz": [float(x) for x in self.frequency],
            "stable": [bool(x) for x in self.stable],
            "reliable": [bool(x) for x in self.reliable],
            "bifurcations": [
                {
                    "type": b["type"],
                    pk: float(b["p"]),
                    amplitude_key: float(b["amplitude"]),
                    "reliable": bool(b.get("reliable", True)),
                }
                for b in self.bifurcations
            ],
            "status": self.status,
            "trivial_multiplier_error": (
                None if self.trivial_error is None else [float(x) for x in self.trivial_error]
            ),
            "warnings": list(self.warnings),
        }

    def save_json(self, path, **kw):
        write_json(path, self.to_dict(**kw))


class _OrbitFamily(eqx.Module):
    """The family of periodic orbits being continued, in coordinates scaled to order one:
    the shooting residual $F$ of `f(t, y, make_args(p, base))` with the section `c`, the
    observable `o` (amplitude of `o . y`) and the scales of `(y, T, p)`."""

    f: object = eqx.field(static=True)
    make_args: object = eqx.field(static=True)
    n_steps: int = eqx.field(static=True)
    solver: object
    base: object
    c: jnp.ndarray
    o: jnp.ndarray
    scale: jnp.ndarray

    def residual(self, x):
        """F at the scaled point x = z / scale."""
        z = x * self.scale
        y0, T, p = z[:-2], z[-2], z[-1]
        y1, _ = flow_map(self.f, y0, T, self.make_args(p, self.base), self.n_steps, self.solver)
        return jnp.concatenate([(y1 - y0) / self.scale[:-2], (self.c @ y0)[None]])

    def orbit(self, x, J):
        """Amplitudes `[half peak to peak, fundamental]` of `o . y` and the multipliers at
        `x`, from the Jacobian `J` of the residual there."""
        z = x * self.scale
        y0, T, p = z[:-2], z[-2], z[-1]
        _, ys = flow_map(self.f, y0, T, self.make_args(p, self.base), self.n_steps, self.solver)
        d = y0.shape[0]
        mu = jnp.linalg.eigvals(J[:d, :d] + jnp.eye(d))
        w = ys @ self.o
        fundamental = 2.0 * jnp.abs(jnp.fft.rfft(w[:-1])[1]) / (w.shape[0] - 1)
        amp = jnp.stack([half_peak_to_peak(w), fundamental])
        return amp, mu[jnp.argsort(-jnp.abs(mu))]


@eqx.filter_jit
def _step(fam, x_pred, a, b, t_orient, rtol, atol, max_steps):
    """One compiled unit: Newton on F(x) = 0, a . x = b from `x_pred` (the pseudo-arclength
    condition, or a fixed amplitude off a Hopf point), then at the solution the unit tangent
    oriented by `t_orient`, the amplitude and the multipliers (both Jacobians are Newton's
    last one: the monodromy's eigenvalues are those of its scaled state block plus I)."""

    def fn(x):
        return jnp.concatenate([fam.residual(x), (a @ x - b)[None]])

    x, J, steps, result = newton(fn, x_pred, rtol, atol, max_steps)
    ok = (result == 0) & jnp.all(jnp.isfinite(x))
    rhs = jnp.zeros(x.shape[0]).at[-1].set(1.0)
    t = jnp.linalg.solve(jnp.concatenate([J[:-1], t_orient[None]]), rhs)
    amp, mu = fam.orbit(x, J)
    return x, ok, steps, t / jnp.linalg.norm(t), amp, mu


def _arclength(fam, x, t, h, tol):
    """The point at arclength `h` along tangent `t` from `x`: `(x, ok, iters, t, amp, mu)`."""
    return _step(fam, x + h * t, t, t @ x + h, t, *tol)


def _nontrivial(mu):
    mu = np.asarray(mu)
    k = int(np.argmin(np.abs(mu - 1.0)))
    return np.delete(mu, k)


def _classify(mu_a, mu_b):
    """The multiplier crossing the unit circle between two points: its type."""
    a, b = _nontrivial(mu_a), _nontrivial(mu_b)
    # Pair the multipliers by nearest neighbour, then take the one whose |mu| - 1 flips.
    out = []
    for m in b:
        k = int(np.argmin(np.abs(a - m)))
        if (abs(a[k]) - 1) * (abs(m) - 1) < 0:
            out.append((a[k], m))
    if not out:
        return None, 0.5
    ma, mb = out[0]
    la, lb = np.log(abs(ma)), np.log(abs(mb))
    frac = la / (la - lb)
    mid = ma + frac * (mb - ma)
    if abs(mid.imag) > 1e-3 * abs(mid):
        return "torus", frac
    return ("period_doubling" if mid.real < 0 else "fold"), frac


def continuation(
    f,
    y0,
    T,
    p0,
    *,
    p_range,
    base=None,
    make_args=None,
    section=None,
    observable=None,
    n_steps: int = 64,
    solver=None,
    ds=0.02,
    ds_min=1e-5,
    ds_max=0.5,
    y_scale=None,
    max_points: int = 200,
    hopf=None,
    rtol=1e-10,
    atol=1e-12,
    max_newton: int = 12,
    param: str = "p",
    min_amplitude=0.0,
) -> Branch:
    """Follow a branch of periodic orbits of `f(t, y, make_args(p, base))` in `p`.

    **Arguments:**

    - `f`: the vector field (static, hashable); `make_args(p, base)` builds its `args`
      (default `(p, base)`), `base` any pytree of fixed parameters.
    - `y0`, `T`, `p0`: a point of the branch (state at phase 0, period s, parameter), or,
      with `hopf`, the Hopf point: `hopf = (v, omega, eps)`, the critical eigenvector of the
      rest Jacobian (complex), its frequency (rad/s) and the first amplitude along it
      (then `y0` is the rest state and `T` is ignored); or `hopf` the dict of
      [`hopf_normal_form`][] (optionally with `"dp"`, default 1 % of the range): the first
      orbit is its predicted cycle `dp` past the Hopf point `p0`, on the side where the cycle
      exists.
    - `p_range`: `(p_start, p_stop)`: the continuation stops when p leaves it; the first
      step goes towards `p_stop` (off a Hopf point: towards growing amplitude).
    - `section`: phase condition vector $c$ (default: last component); `observable`: the
      vector $o$ whose $o\\cdot y$ gives `Branch.amplitude` (default: first component).
    - `n_steps`, `solver`: the shooting map (see [`periodic_orbit`][]).
    - `ds`, `ds_min`, `ds_max`: arclength steps, in coordinates scaled by `y_scale` (default:
      the first state's largest component), the first period and the parameter's size.
    - `max_points`, `rtol`, `atol`, `max_newton`: limits and Newton's tolerances.
    - `min_amplitude`: stop when the orbit shrinks below it (back onto the rest branch).

    **Returns:** a [`Branch`][].
    """
    make_args = default_args if make_args is None else make_args
    y0 = jnp.asarray(y0, dtype=float)
    d = y0.shape[0]
    c = jnp.asarray(np.eye(d)[-1] if section is None else section, dtype=float)
    o = jnp.asarray(np.eye(d)[0] if observable is None else observable, dtype=float)
    p_lo, p_hi = sorted(float(v) for v in p_range)
    y_start, T, p0, y_dir = _start(np.asarray(y0), T, p0, hopf, c, o, p_hi - p_lo)
    if y_scale is None:
        y_scale = max(float(np.max(np.abs(y_start))), 1e-12)
    ys = np.broadcast_to(np.asarray(y_scale, dtype=float), (d,))
    scale = jnp.asarray(np.r_[ys, float(T), max(abs(float(p0)), 0.1 * (p_hi - p_lo), 1e-12)])
    fam = _OrbitFamily(
        f=f,
        make_args=make_args,
        n_steps=int(n_steps),
        solver=_differentiable(solver, "lax"),
        base=base,
        c=c,
        o=o,
        scale=scale,
    )
    x = jnp.asarray(np.r_[y_start, float(T), float(p0)]) / scale
    tol = (rtol, atol, max_newton)
    forward = float(p_range[1]) >= float(p_range[0])
    x, ok, _, t, amp, mu = _first_orbit(fam, x, hopf, y_dir, ys, forward, tol)
    if not bool(ok):
        return Branch.empty(param, "no orbit at the start")
    if isinstance(hopf, dict):
        # Newton may land on the orbit's other crossing of the section (the state at phase 0
        # then points the other way from the rest state): growth is away from the rest state
        # as found, not as predicted.
        away = np.r_[np.asarray(x)[:d] - np.asarray(y0) / ys, 0.0, 0.0]
        if float(np.asarray(t) @ away) < 0:
            t = -t
    first = (np.asarray(x), np.asarray(t), (float(amp[0]), np.asarray(mu), float(amp[1])))
    steps = _Steps(ds, ds_min, ds_max, max_points, (p_lo, p_hi), min_amplitude, tol)
    pts, tans, data, status = _march(fam, first, steps)
    br = _assemble(fam, pts, tans, data, param, status, tol)
    br.warnings += _short_of_range(br, steps, float(p_range[1]))
    return br


def _short_of_range(br, steps, p_stop):
    """The warning of a branch that stopped before leaving its range or reaching the rest
    branch (out of `max_points`, or its step shrank below `ds_min`)."""
    if br.status not in ("max_points", "step_too_small") or not len(br.p):
        return []
    why = (
        f"ran out of max_points = {steps.max_points}"
        if br.status == "max_points"
        else f"its step fell below ds_min = {steps.ds_min:g}"
    )
    return [
        f"the branch stopped at {br.param} = {br.p[-1]:.4g}, short of the requested "
        f"{steps.p_range[0]:.4g}..{steps.p_range[1]:.4g} (towards {p_stop:.4g}): it {why}"
        + (" (raise max_points or ds_max)" if br.status == "max_points" else "")
    ]


def _start(y0, T, p0, hopf, c, o, width):
    """The first point's guess `(y_start, T, p0, y_dir)` (see [`continuation`][]'s `hopf`),
    `y_dir` the unit direction of growth off a Hopf point (None otherwise)."""
    if isinstance(hopf, dict):
        # The normal-form predictor: the first cycle |dp| past the Hopf point, on the side
        # where it exists (there for l1 < 0 the rest is unstable; for l1 > 0 it is stable).
        dp = float(hopf.get("dp", 0.01 * width))
        side = cycle_side(hopf)
        y_start, T, _ = hopf_cycle(hopf, y0, side * dp, section=np.asarray(c))
        return y_start, T, float(p0) + side * dp, (y_start - y0) / np.linalg.norm(y_start - y0)
    if hopf is not None:
        v, omega, eps = hopf
        v = np.asarray(v, complex)
        # The phase of v for which c . Re(v e^{i th}) = 0 with o . y > 0.
        th = np.angle(c @ v) + np.pi / 2 if abs(c @ v) > 0 else 0.0
        y_dir = np.real(v * np.exp(-1j * th))
        y_dir = y_dir / np.linalg.norm(y_dir) * np.sign(o @ y_dir or 1.0)
        return y0 + eps * y_dir, 2 * np.pi / float(omega), p0, y_dir
    return y0, T, p0, None


def _first_orbit(fam, x, hopf, y_dir, ys, forward, tol):
    """Newton from the first guess `x`: at the fixed parameter (a plain start, or the
    normal form's cycle) or at a fixed amplitude along `y_dir` off a Hopf point; the
    tangent points to growth off a Hopf point, else towards the range's end."""
    d = ys.shape[0]
    if isinstance(hopf, dict):
        a = jnp.zeros(d + 2).at[-1].set(1.0)
        return _step(fam, x, a, a @ x, jnp.asarray(np.r_[y_dir / ys, 0.0, 0.0]), *tol)
    if hopf is not None:
        a = jnp.asarray(np.r_[y_dir * ys / ys.max(), 0.0, 0.0])
        grow = jnp.asarray(np.r_[y_dir / ys, 0.0, 0.0])
        return _step(fam, x, a, hopf[2] / ys.max(), grow, *tol)
    a = jnp.zeros(d + 2).at[-1].set(1.0 if forward else -1.0)
    return _step(fam, x, a, a @ x, a, *tol)


@dataclasses.dataclass(frozen=True)
class _Steps:
    """The step control of [`continuation`][]: arclength steps `ds` (first), `ds_min`,
    `ds_max`; `max_points`; the parameter's range `p_range` (sorted); `min_amplitude`;
    Newton's `tol = (rtol, atol, max_newton)`."""

    ds: float
    ds_min: float
    ds_max: float
    max_points: int
    p_range: tuple
    min_amplitude: float
    tol: tuple


def _march(fam, first, steps: _Steps):
    """Pseudo-arclength steps from the first point `(x, t, (amplitude, multipliers))`:
    `(points, tangents, data, status)`, `status` why it stopped."""
    x, t = jnp.asarray(first[0]), jnp.asarray(first[1])
    pts, tans, data = [first[0]], [first[1]], [first[2]]
    max_newton = steps.tol[2]
    h = float(steps.ds)
    while len(pts) < steps.max_points:
        x_new, ok, iters, t_new, amp, mu = _arclength(fam, x, t, h, steps.tol)
        # A step whose corrector travelled far from the predictor, or whose tangent turned
        # sharply, may have jumped to another branch (seen on the Parkinson-Smith harvester:
        # the unstable branch ran into the stable one and back to the Hopf point, missing a
        # fold): shorten it, as AUTO's and MatCont's angle control do.
        moved = float(jnp.linalg.norm(x_new - (x + h * t)))
        turned = float(t_new @ t)
        jumped = moved > _MAX_CORRECTION * h or turned < _MIN_COS_TURN
        if not bool(ok) or int(iters) > max_newton // 2 + 1 or jumped:
            h *= 0.5
            if h < steps.ds_min:
                return pts, tans, data, "step_too_small"
            continue
        x, t = x_new, t_new
        pts.append(np.asarray(x))
        tans.append(np.asarray(t))
        data.append((float(amp[0]), np.asarray(mu), float(amp[1])))
        # Few Newton iterations: the predictor was good, lengthen the step.
        h = min(h * (2.0 if int(iters) <= 3 else 1.2), steps.ds_max)
        p = float(x[-1] * fam.scale[-1])
        if not (steps.p_range[0] <= p <= steps.p_range[1]):
            return pts, tans, data, "left_range"
        if data[-1][0] < steps.min_amplitude:
            return pts, tans, data, "reached_rest"
    return pts, tans, data, "max_points"


def _refine_fold(fam, x, t, ds, tol):
    """Secant on the tangent's p component along the arclength from point `x`; returns the
    fold's `(p, amplitude)`."""
    a, fa = 0.0, float(t[-1])
    b = ds
    r = _arclength(fam, x, t, b, tol)
    fb = float(r[3][-1])
    best = r
    for _ in range(8):
        if fb == fa:
            break
        m = b - fb * (b - a) / (fb - fa)
        r = _arclength(fam, x, t, m, tol)
        if not bool(r[1]):
            break
        fm = float(r[3][-1])
        a, fa, b, fb, best = b, fb, m, fm, r
        if abs(fm) < 1e-10:
            break
    return float(best[0][-1] * fam.scale[-1]), float(best[4][0])


def _crossing_modulus(mu, kind):
    """log|mu| of the non-trivial multiplier of `kind` farthest out: the real negative one
    (period doubling) or a complex one (torus)."""
    m = _nontrivial(mu)
    sel = (
        (m.real < 0) & (np.abs(m.imag) <= 1e-3 * np.abs(m))
        if kind == "period_doubling"
        else (np.abs(m.imag) > 1e-3 * np.abs(m))
    )
    return float(np.log(np.abs(m[sel]).max())) if sel.any() else np.nan


def _refine_crossing(fam, x, t, ds, kind, f0, tol):
    """Secant on log|mu| of the crossing multiplier along the arclength from point `x`;
    returns `(p, amplitude)` where it reaches the unit circle."""
    a, fa = 0.0, f0
    r = _arclength(fam, x, t, ds, tol)
    b, fb, best = ds, _crossing_modulus(r[5], kind), r
    for _ in range(8):
        if not np.isfinite(fb) or fb == fa:
            break
        m = b - fb * (b - a) / (fb - fa)
        r = _arclength(fam, x, t, m, tol)
        fm = _crossing_modulus(r[5], kind)
        if not bool(r[1]) or not np.isfinite(fm):
            break
        a, fa, b, fb, best = b, fb, m, fm, r
        if abs(fm) < 1e-10:
            break
    return float(best[0][-1] * fam.scale[-1]), float(best[4][0])


def _crossings(fam, X, tans, amp, mu, nout, good, tol):
    """The bifurcations of cycles between consecutive points `X` (scaled) of the branch."""
    Z = X * np.asarray(fam.scale)
    bifs = []
    tp = np.array([t[-1] for t in tans])
    for i in range(len(X) - 1):
        if tp[i] * tp[i + 1] < 0:
            ds = float(np.dot(tans[i], X[i + 1] - X[i]))
            p_f, a_f = _refine_fold(fam, jnp.asarray(X[i]), jnp.asarray(tans[i]), ds, tol)
            bifs.append({"type": "fold", "p": p_f, "amplitude": a_f, "index": i})
        elif nout[i] != nout[i + 1]:
            kind, frac = _classify(mu[i], mu[i + 1])
            if kind is None or kind == "fold":
                # A +1 crossing without a turn of the branch: a branch point; report it as fold
                # only when the tangent turns (above), so skip it here.
                continue
            p_c = float(Z[i, -1] + frac * (Z[i + 1, -1] - Z[i, -1]))
            a_c = float(amp[i] + frac * (amp[i + 1] - amp[i]))
            f0 = _crossing_modulus(mu[i], kind)
            if np.isfinite(f0):
                ds = float(np.dot(tans[i], X[i + 1] - X[i]))
                p_c, a_c = _refine_crossing(
                    fam, jnp.asarray(X[i]), jnp.asarray(tans[i]), ds, kind, f0, tol
                )
            reliable = bool(good[i] and good[i + 1])
            bifs.append(
                {"type": kind, "p": p_c, "amplitude": a_c, "index": i, "reliable": reliable}
            )
    return bifs


def _assemble(fam, pts, tans, data, param, status, tol):
    """The [`Branch`][] of the points found, with its stability and bifurcations."""
    X = np.array(pts)
    Z = X * np.asarray(fam.scale)
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(X, axis=0), axis=1))]
    amp = np.array([d[0] for d in data])
    mu = np.array([np.asarray(d[1]) for d in data])
    nout = np.array([np.sum(np.abs(_nontrivial(m)) > 1.0) for m in mu])
    triv = np.array([float(np.min(np.abs(np.asarray(m) - 1.0))) for m in mu])
    good = triv <= TRIVIAL_TOL
    bifs = _crossings(fam, X, tans, amp, mu, nout, good, tol)
    warns = []
    if not good.all():
        bad = np.nonzero(~good)[0]
        pb = Z[bad, -1]
        n_bad = sum(1 for b in bifs if not b.get("reliable", True))
        warns.append(
            f"{bad.size} of {len(X)} points have a trivial Floquet multiplier off 1 by more than "
            f"{TRIVIAL_TOL:g} (up to {triv.max():.3g}, {param} in {pb.min():.4g}..{pb.max():.4g}):"
            " the shooting map is under-resolved there (raise n_steps); their stability"
            + (f" and {n_bad} crossing(s) beside them are" if n_bad else " is")
            + " not reliable"
        )
    return Branch(
        s=s,
        p=Z[:, -1],
        T=Z[:, -2],
        y0=Z[:, :-2],
        amplitude=amp,
        fundamental=np.array([d[2] for d in data]),
        multipliers=mu,
        stable=nout == 0,
        bifurcations=bifs,
        param=param,
        status=status,
        trivial_error=triv,
        warnings=warns,
    )
