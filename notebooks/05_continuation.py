# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 05 - Limit cycles directly: periodic orbits, continuation, bifurcation diagrams
#
# A transient shows one stable cycle, the one its initial condition leads to. Shooting
# (`fj.periodic_orbit`) solves for the cycle itself, stable or not, and pseudo-arclength
# continuation (`fj.continuation`) follows it through folds. Here: the harvester's cycle at
# the default, and the hysteresis of a Parkinson-Smith galloping law, first on a 1-DOF
# oscillator against Krylov-Bogoliubov averaging, then in the harvester.

# %%
import os

import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np
import io

from IPython.display import Image, display

import feh_jax as fj
from feh_jax import plots

FAST = os.environ.get("FEH_JAX_FAST") == "1"
model, table = fj.default_model(), fj.default_table()


def show(fig):
    """Inline PNG whatever the backend (feh_jax.plots selects Agg)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    display(Image(data=buf.getvalue()))

# %% [markdown]
# ## The default cycle at 0.63 m/s
# Newton on the state at "tip velocity zero" and the period; Floquet multipliers from the
# monodromy matrix (one of them is the trivial 1).

# %%
orb = fj.harvester_orbit(model, 0.63, table, n_steps=128)
print("converged:", bool(orb.converged), " f = %.6f Hz" % float(orb.frequency_Hz),
      " a = %.4f mm" % (1e3 * float(orb.amplitude_m)))
print("multipliers:", np.asarray(orb.multipliers), " stable:", bool(orb.stable))
print("harmonics (mm):", np.round(1e3 * np.asarray(orb.harmonics_m(3)), 4))

# %% [markdown]
# ## Parkinson-Smith on a 1-DOF oscillator
# $Y'' + 2\zeta Y' + Y = n U^2 C_{Fy}(Y'/U)$, with $\zeta = n A_1/2$ so that the rest
# position loses stability at U = 1 (a Hopf point). Averaging predicts the folds at
# u = 1.237 and 1.835.

# %%
A = fj.PARKINSON_SMITH


def ps(t, y, a):
    U, (n, zeta) = a
    s = y[1] / U
    C = A[0] * s - A[1] * s**3 + A[2] * s**5 - A[3] * s**7
    return jnp.array([y[1], -y[0] - 2 * zeta * y[1] + n * U**2 * C])


n_mass = 4.3e-4
br1 = fj.continuation(ps, jnp.zeros(2), None, 1.0, p_range=(0.9, 2.4),
                      base=(n_mass, n_mass * A[0] / 2),
                      hopf=(np.array([1, 1j]) / np.sqrt(2), 1.0, 0.02),
                      n_steps=48 if FAST else 64, ds=0.05, y_scale=0.3)

g = np.polynomial.Polynomial([A[0] / 2, -3 * A[1] / 8, 5 * A[2] / 16, -35 * A[3] / 128])
x = np.linspace(0, 0.09, 400)
u_kb = A[0] / (2 * g(x))
print("folds (continuation):", [round(b["p"], 4) for b in br1.of_type("fold")])
xs = np.sort(g.deriv().roots().real)
print("folds (averaging):   ", list(np.round(A[0] / (2 * g(xs)), 4)))

fig, ax = plt.subplots(figsize=(6.4, 4.2))
ok = (u_kb > 0) & (u_kb < 2.4)
ax.plot(u_kb[ok], u_kb[ok] * np.sqrt(x[ok]), color="tab:orange", lw=4, alpha=0.4,
        label="Krylov-Bogoliubov")
p, a, st = br1.p, br1.amplitude, br1.stable
ax.plot(np.where(st, p, np.nan), np.where(st, a, np.nan), "k-", label="stable (shooting)")
ax.plot(np.where(~st, p, np.nan), np.where(~st, a, np.nan), "k--", label="unstable")
for b in br1.of_type("fold"):
    ax.plot(b["p"], b["amplitude"], "rs", mfc="none", ms=8)
ax.set_xlabel("U / U_onset")
ax.set_ylabel("Y amplitude (D)")
ax.legend()
show(fig)

# %% [markdown]
# ## The harvester with a Parkinson-Smith table
# The VI-only model with structural damping ζ_s = 0.2 and `fj.parkinson_smith_table()` (no
# drag; the lift reproduces the prism's transverse force). `fj.harvester_continuation`
# starts at the first destabilising Hopf point of the rest branch and follows the cycles
# through both folds. The same runs from the shell as
# `feh-jax continue --params P --table T --U 0.2:0.8 --out DIR`.

# %%
ps_model = fj.Harvester(beam=model.beam, vi=model.vi, fluid=model.fluid,
                        effects=(fj.StructuralDamping(0.2),))
ps_table = fj.parkinson_smith_table()
br = fj.harvester_continuation(ps_model, (0.2, 0.8), ps_table, n_steps=64 if FAST else 96,
                               ds_max=0.08)
for b in br.bifurcations:
    print(f'{b["type"]:12s} U = {b["p"]:.4f} m/s   a = {1e3 * b["amplitude"]:.3f} mm')
# How far to trust the branch: the trivial Floquet multiplier is exactly 1 for the exact
# orbit, so its distance from 1 measures the shooting map's error (warned above 1e-2).
print(f"largest trivial-multiplier error: {br.trivial_error.max():.1e}")
for w in br.warnings:
    print("warning:", w)
hopf = br.of_type("hopf")[0]["p"]
folds = sorted(b["p"] for b in br.of_type("fold"))
print("folds / Hopf speed:", np.round(np.array(folds) / hopf, 3), "(averaging: 1.237, 1.835)")
unstable = br.p[~br.stable]
assert len(folds) == 2 and len(unstable) > 3
assert (unstable >= folds[0] - 1e-6).all() and (unstable <= folds[1] + 1e-6).all()
show(plots.bifurcation_diagram(br))

# %% [markdown]
# Between the folds two stable cycles coexist, separated by the unstable one (dashed): a
# sweep from one initial condition reports only one of them, and jumps at a fold.
