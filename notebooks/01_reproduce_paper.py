# ---
# jupyter:
#   jupytext:
#     formats: ipynb,py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.19.8
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 01 - Reproducing Sciortino, Lombardi & Prestininzi (2023) with feh_jax
#
# The paper's model (Eq. 12 with Eq. 14) on the embedded default data. The data are
# *representative*, not the authors' (they published neither the CFD table nor the VI mass):
# `scripts/infer_defaults.py` infers them in the open, and the README lists every source.

# %%
import os
import dataclasses
import numpy as np
import matplotlib.pyplot as plt
import feh_jax as fj
fj.enable_compilation_cache()  # compiled programs kept in ~/.cache/feh_jax for the next session
from feh_jax import plots

FAST = os.environ.get("FEH_JAX_FAST") == "1"
T = 12.0 if FAST else 45.0

# %% [markdown]
# ## Appendix A: the equivalent homogeneous beam
# Minimise Eq. A1 under Eqs. A2-A3 with Lagrange multipliers (Eq. A4), differentiably in JAX.

# %%
beam, info = fj.equivalent_beam()
print(f"E = {float(beam.E)/1e9:.2f} GPa (Table A1: 234), rho = {float(beam.rho):.0f} kg/m3 (7171), "
      f"h = {float(beam.h)*1e3:.4f} mm (0.316); KKT residual {float(info['kkt_residual']):.1e}")
b_fit, misfit = fj.infer_beam_width()
print(f"beam width that reproduces Table A1: {float(b_fit)*1e3:.2f} mm -> the nominal 50 mm")

# %% [markdown]
# ## Modes and Galerkin constants (Eq. 13)

# %%
model = fj.default_model()
table = fj.default_table()
for k, v in model.galerkin().items():
    print(f"{k:>8s} = {v:.6g}")
xi = np.linspace(0, 1, 200)
fig, ax = plt.subplots(figsize=(6, 3))
for lam in fj.cantilever_roots(3):
    ax.plot(xi, fj.mode_shape(xi, lam), label=f"lambda = {lam:.4f}")
ax.set_xlabel("x / L"); ax.set_ylabel("z_i"); ax.legend(); plt.show()

# %% [markdown]
# ## One mode is enough: the tip-mass frequency against the exact root
# Galerkin with N modes converges to the root of
# $1 + \cos\lambda\cosh\lambda + \mu\lambda(\cos\lambda\sinh\lambda - \sin\lambda\cosh\lambda) = 0$.

# %%
mu = float(model.vi.m / (model.beam.rhoS * model.beam.L))
exact = float(model.beam.a) * (fj.tip_mass_root(mu) / float(model.beam.L))**2
for n in (1, 2, 3, 5):
    md = dataclasses.replace(model, effects=(), n_modes=n).modal()
    w = np.sqrt(np.min(np.linalg.eigvals(np.linalg.solve(md.M, md.K)).real))
    print(f"N = {n}: omega_1 = {w:.4f} rad/s, error {w/exact-1:+.2e}")

# %% [markdown]
# ## The recorded oscillation (Fig. 4, reconstructed) and the model at the paper's gamma, beta

# %%
t_rec, w_rec = fj.reconstructed_record()
plots.fig4_record(t_rec, w_rec); plt.show()
traj = fj.simulate(model, fj.U_DEFAULT, table, t1=T, fs=200.0)
osc = fj.oscillation(traj)
print(f"model: f = {osc['frequency_Hz']:.4f} Hz (paper 3.6), a = {osc['amplitude_m']*1e3:.3f} mm (8.9), "
      f"max |alpha_r| = {osc['max_abs_alpha_r_deg']:.1f} deg (< 20), max rotation {osc['max_tip_rotation_deg']:.1f} deg")
plots.fig5_comparison(t_rec, w_rec, np.asarray(traj.t), np.asarray(traj.w)); plt.show()

# %% [markdown]
# ## The "commonly employed approach": the VI alone
# Without the direct fluid-beam terms the harvester gallops at its structural frequency, far
# from the record.

# %%
base = dataclasses.replace(model, effects=())
tb = fj.simulate(base, fj.U_DEFAULT, table, t1=T, fs=200.0)
ob = fj.oscillation(tb)
print(f"VI only: f = {ob['frequency_Hz']:.2f} Hz, a = {ob['amplitude_m']*1e3:.2f} mm")
plots.fig5_comparison(t_rec, w_rec, np.asarray(tb.t), np.asarray(tb.w), mod_label="VI-only model"); plt.show()

# %% [markdown]
# ## Power transfers (Sec. 3.2, Fig. 7)

# %%
bal = fj.power_balance(traj)
print(f"P_f->b = {bal['P_f_to_b_W']*1e3:.4f} mW, P_f->VI = {bal['P_f_to_VI_W']*1e3:.4f} mW, "
      f"balance error {bal['relative_error']:.2e} (paper: 4 %)")
plots.fig7_power(traj, bal); plt.show()
