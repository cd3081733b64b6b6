r"""The learned tip force of the discovery stage and its training through the ODE.

$$F_\theta(w, \dot w, U, t) = F_s\,\mathrm{MLP}_\theta(w/a, \dot w/(2\pi f_0 a), U/U_{max},
  \tanh(\dot w/v_r)) + \sum_l A_l \sin(2\pi f_l t + \varphi_{r,l}),$$

a small network (equinox MLP, its last layer started at zero: the force starts absent) plus
one Fourier term per residual spectral line that no modelled motion explains, each with a
shared amplitude $A_l$ (N) and frequency $f_l$ (Hz, started at the line) and a phase
$\varphi_{r,l}$ per record $r$: a record's time origin is arbitrary, so the phase is a
nuisance. $a$ (m) and $f_0$ (Hz) are the records' mean amplitude and fundamental, $F_s$
(N) the force that moves the tip by $a$ quasi-statically, $\zeta\omega_0^2 a/z_1(L)^2$.
The fourth input, $\tanh(\dot w/v_r)$ with $v_r$ = 3 mm/s, lets a small network form the
step of dry friction, a hundredth of the velocity range wide, that its smooth units cannot
form in a few hundred steps.

**Training** (optax Adam, reverse mode through the fixed-step solve) minimises
$$\chi^2(\theta) + \lambda\,n\,\overline{(F_{MLP}/F_s)^2},$$
with $\chi^2$ the whitened residuals of the same signature features as calibration and
diagnosis ([`CampaignResiduals`][feh_jax._diagnosis.lanes.CampaignResiduals], the final
fit's parameters fixed), $n$ the number of residuals and the mean over the network's
output on a grid of the records' states. The penalty alone does not hold the network at
zero where nothing is missing: its scale $F_s$ is some $10^4$ times the force that moves the
features by one scatter (measured on a null campaign, three speeds, 20-s records: 5.4e-6 N
against $F_s$ = 0.061 N). There 150 steps took $\chi^2$ only from 4.31 to 3.76 (its
expected value is 10), but the network learned 6.9e-5 N RMS, which moved the frequency
feature by 12.6 scatters while the free parameters moved it back: a direction that the
features do not see, and a force that the sparse regression then read as terms. So
training stops, by the discrepancy principle, once $\chi^2$ is at most its expected value
$\nu = n - p$ for the $p$ fitted parameters: below it, a force fits the noise. On records
that the model explains to their noise ($\chi^2 \le \nu$) no step is taken and the
network stays at zero; where it trains but lowers $\chi^2$ by less than one term's price,
the stage learns nothing (`feh_jax._discovery.stage`).
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from .._effects import AbstractEffect
from .._progress import Progress

__all__ = ["LearnedForce", "init_learned", "train"]

# The trained coordinate of a line's frequency moves it by this fraction per unit: a line's
# basin is a fraction of a percent wide (`feh_jax._diagnosis.propose`), so an optimiser step
# of order 0.01 must move it by 1e-5, not by a percent.
_F_STEP = 1e-3
_V_REF = 3e-3  # m/s: the smoothing of the network's friction input


class LearnedForce(AbstractEffect):
    """The learned tip force (module docstring); no coefficients of the library's kind."""

    name: ClassVar[str] = "learned_force"
    signature: ClassVar[str] = "a learned tip force (discovery)"
    mlp: eqx.nn.MLP
    scale_in: jnp.ndarray
    F_s: jnp.ndarray
    amp: jnp.ndarray
    f_line: jnp.ndarray
    u_f: jnp.ndarray
    phase: jnp.ndarray
    U_rec: jnp.ndarray
    free_f: jnp.ndarray  # 1 where a line's frequency is trained, 0 where it is measured

    def network(self, w, dw, U):
        """The network's part of the force (N)."""
        x = jnp.stack([w, dw, U]) / self.scale_in
        return self.F_s * self.mlp(jnp.append(x, jnp.tanh(dw / _V_REF)))[0]

    def lines(self, U, t):
        """The Fourier part (N), with the phases of the record at speed `U` (m/s)."""
        r = jnp.argmin(jnp.abs(self.U_rec - U))
        return jnp.sum(self.amplitudes * jnp.sin(2 * jnp.pi * self.frequencies * t + self.phase[r]))

    @property
    def amplitudes(self):
        """The lines' amplitudes $A_l$ (N)."""
        return self.F_s * self.amp

    @property
    def frequencies(self):
        """The lines' frequencies $f_l$ (Hz)."""
        return self.f_line * jnp.exp(_F_STEP * self.free_f * self.u_f)

    def tip_force(self, w, dw, U, t):
        return self.network(w, dw, U) + self.lines(U, t)

    def force(self, ctx):
        return self.tip_force(ctx.w_tip, ctx.dw_tip, ctx.U, ctx.t) * ctx.modal.z_tip


def init_learned(model, U, f0, a_ref, line_f, line_amp, width=16, depth=2, seed=0, free_f=None):
    """A `LearnedForce` for records at `U` (m/s) of fundamental `f0` (Hz) and amplitude
    `a_ref` (m), with Fourier terms at `line_f` (Hz), started at the amplitudes `line_amp`
    (N); the network's last layer is zero. The trained amplitudes are in units of $F_s$.
    `free_f` (per line, default all True): whether a line's frequency is trained; a
    frequency measured from the records is held."""
    modal = model.modal()
    z1, zeta = float(modal.z_tip[0]), float(modal.zeta)
    a, f = float(np.mean(a_ref)), float(np.mean(f0))
    F_s = zeta * (2 * np.pi * f) ** 2 * a / z1**2
    mlp = eqx.nn.MLP(4, 1, width, depth, activation=jnp.tanh, key=jax.random.PRNGKey(seed))
    last = mlp.layers[-1]
    mlp = eqx.tree_at(lambda m: (m.layers[-1].weight, m.layers[-1].bias), mlp,
                      (jnp.zeros_like(last.weight), jnp.zeros_like(last.bias)))  # fmt: skip
    L = len(line_f)
    return LearnedForce(
        mlp=mlp,
        scale_in=jnp.array([a, 2 * np.pi * f * a, float(np.max(U))]),
        F_s=jnp.asarray(F_s),
        amp=jnp.asarray(np.asarray(line_amp, float).reshape(L) / F_s),
        f_line=jnp.asarray(np.asarray(line_f, float).reshape(L)),
        u_f=jnp.zeros(L),
        phase=jnp.zeros((len(U), L)),
        U_rec=jnp.asarray(np.asarray(U, float)),
        free_f=jnp.asarray(np.ones(L) if free_f is None else np.asarray(free_f, float)),
    )


def _trainable(lf):
    """The filter of the trained leaves: the network, the amplitudes, frequencies, phases."""
    spec = jax.tree_util.tree_map(lambda _: False, lf)
    return eqx.tree_at(
        lambda m: (m.mlp, m.amp, m.u_f, m.phase),
        spec,
        (jax.tree_util.tree_map(eqx.is_inexact_array, lf.mlp), True, True, True),
    )


def train(residuals, theta, active, E, lf, grid, *, steps=150, lr=0.02, lam=1.0, target=None,
          progress=True):  # fmt: skip
    """Train `lf` through the ODE: `residuals` a `CampaignResiduals` (reverse mode) whose
    model carries `lf`, from the fitted `theta` with the fit's free coordinates (`E` (P, p)
    selects them; `active` (P,) marks them) trained too, so that the network need not
    learn what the fitted terms already do; `grid` (G, 3) states (w m, dw m/s, U m/s) on
    which the network's output is penalised; training stops once chi^2 is at most
    `target` (None: never; module docstring). **Returns:** `(lf, theta, chi2)`, the
    trained force, coordinates and the chi^2 of each step."""
    n = float(np.sum(np.asarray(residuals.weight) > 0))
    idx = [e.name for e in residuals.model.effects].index(LearnedForce.name)
    grid = jnp.asarray(grid)

    def loss(both, static):
        params, x = both
        f = eqx.combine(params, static)
        res = eqx.tree_at(lambda r: r.model.effects[idx], residuals, f)
        r, _ = res.residuals(theta + E @ x, active)
        net = jax.vmap(lambda g: f.network(*g))(grid) / f.F_s
        return r @ r + lam * n * jnp.mean(net**2), r @ r

    params, static = eqx.partition(lf, _trainable(lf))
    params = (params, jnp.zeros(E.shape[1]))
    opt = optax.adam(lr)
    state = opt.init(params)

    @eqx.filter_jit
    def step(params, state):
        (_, chi2), g = jax.value_and_grad(loss, has_aux=True)(params, static)
        g = jax.tree_util.tree_map(lambda x: jnp.where(jnp.isfinite(x), x, 0.0), g)
        upd, state = opt.update(g, state, params)
        return eqx.apply_updates(params, upd), state, chi2

    hist = []
    bar = Progress(steps, "discover: training the learned force", enabled=progress)
    best = (np.inf, params)
    for k in range(steps):
        new, state, chi2 = step(params, state)
        hist.append(float(chi2))
        if hist[-1] < best[0]:
            best = (hist[-1], params)
        if target is not None and hist[-1] <= target:  # at the noise: stop (`params` kept)
            break
        params = new
        bar.update(k + 1, chi2=hist[-1])
    bar.close("done")
    return eqx.combine(best[1][0], static), theta + E @ best[1][1], hist
