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
# # 06 - Piezoelectric voltage, power into a load, and design by gradient
#
# The paper's experiment recorded the open-circuit voltage of a PI PZT patch (2.05 g) glued
# on the steel lamina, but published only the motion. Here the patch is inferred from
# PIC255 catalogue constants (`fj.infer_patch`, written to `feh_jax/data/electrical.json`),
# the Erturk-Inman coupling is added to the paper's model, and the load is designed by
# gradient. `FEH_JAX_FAST=1` (set by the tests) shortens every run.

# %%
import os

import matplotlib.pyplot as plt
import numpy as np

import feh_jax as fj
from feh_jax import plots

# %matplotlib inline

FAST = os.environ.get("FEH_JAX_FAST") == "1"
table = fj.default_table()
prov = fj._defaults.provenance()["electrical"]
nom = prov["nominal"]
print(
    f"patch: h_p = {nom['h_p_m'] * 1e3:.2f} mm, length = {nom['length_m'] * 1e3:.1f} mm, "
    f"h_pc = {nom['h_pc_m'] * 1e3:.4f} mm, Gamma = {nom['Gamma_C']:.3e} C, "
    f"C_p = {nom['C_p_F'] * 1e9:.1f} nF"
)

# %% [markdown]
# ## Voltage on the recorded motion
#
# In open circuit the charge is conserved, $C_pV = \theta_1A_1$, so the voltage follows the
# tip motion kinematically: $V(t) = \theta_1 w(L,t)/(z_1(L)C_p)$. On the reconstructed
# record (the paper's fitted sine plus noise, not measured data):

# %%
t, w = fj.reconstructed_record()
model_oc = fj.default_piezo_model()  # open circuit
md = model_oc.modal()
V = float(md.theta[0]) * w / (float(md.z_tip[0]) * float(model_oc.electrical.C_p))
lo, hi = prov["V_oc_amplitude_band_V"]
print(
    f"predicted open-circuit amplitude: {nom['V_oc_amplitude_V']:.1f} V "
    f"(patch thickness band 0.1-0.3 mm: {lo:.1f}-{hi:.1f} V)"
)
fig, ax = plt.subplots(figsize=(9, 3))
ax.plot(t, V, "k-", lw=0.6)
ax.set_xlim(0, 3)
ax.set_xlabel("t (s)")
ax.set_ylabel("V (V)")
ax.set_title("Open-circuit voltage predicted for the recorded motion (first 3 s)")
plt.show()

# %% [markdown]
# ## Power map over speed and load
#
# One vmapped sweep over $U$ and `electrical.R`. The default's mechanical part is the
# paper's model unchanged; with the patch the motion changes a lot, since the patch's
# open-circuit stiffening $\theta^2/C_p$ (6.7 % of $K_{11}$) is of the order of the net
# stiffness left by the $\beta$ term.

# %%
U = np.array([0.6, 0.63]) if FAST else np.linspace(0.58, 0.65, 8)
R = np.geomspace(1e5, 2e6, 5 if FAST else 13)
pm = fj.power_map(
    fj.default_piezo_model(R=4e5), U, R, table, t1=12.0 if FAST else 40.0, fs=50.0, dt=5e-3
)
plots.power_map_figure(pm)
plt.show()
for i, u in enumerate(pm["U"]):
    if pm["P_opt_W"][i] is not None:
        R_opt = pm["R_opt_ohm"][i]
        print(
            f"U = {u:.3f} m/s: best P_el = {pm['P_opt_W'][i] * 1e3:.3f} mW, "
            f"R_opt = {R_opt if R_opt is None else f'{R_opt:.3g}'} ohm, "
            f"efficiency = {pm['efficiency_opt'][i]:.4f}"
        )

# %% [markdown]
# ## The optimal load, then the load and the VI mass, by gradient
#
# `fj.optimize_design` maximises the mean power on the limit cycle (here through a
# transient; the steady-state evaluator is one swappable function), with the constraints
# max $|\alpha_r|$ within the table, a margin to static divergence and the tip rotation
# within the small-deflection limit, and a local grid check around the optimum. (With
# `FEH_JAX_FAST=1` the runs are too short to converge; `feh-jax optimize` gives the
# converged numbers quoted in the README.)

# %%
s = fj.DesignSettings(
    t1=16.0 if FAST else 40.0,
    window=6.0 if FAST else 10.0,
    steps=6 if FAST else 30,
    learning_rate=0.1,
    grid_points=3 if FAST else 7,
)
start = fj.default_piezo_model(R=6e5)
res_R = fj.optimize_design(start, 0.63, ["electrical.R"], table, settings=s)
res_Rm = fj.optimize_design(res_R.model, 0.63, ["electrical.R", "vi.m"], table, settings=s)
for name, r in (("R", res_R), ("R and vi.m", res_Rm)):
    print(
        f"free {name}: {r.parameters}, P_el = {r.objective_W * 1e3:.4f} mW "
        f"(start {r.baseline_W * 1e3:.4f} mW, gain x{r.gain:.3f}); active constraints: "
        f"{[k for k, c in r.constraints.items() if c['active']]}; grid check best at optimum: "
        f"{[g['confirmed'] for g in r.grid_check.values()]}"
    )
plots.design_figure(res_Rm)
plt.show()

# %% [markdown]
# ## Optimised design against the baseline

# %%
fig, ax = plt.subplots(figsize=(9, 3))
for label, m in (("start R = 600 kohm", start), ("optimised", res_Rm.model)):
    tr = fj.simulate(m, 0.63, table, t1=s.t1, fs=100.0, w0=5e-3)
    ax.plot(np.asarray(tr.t), np.asarray(tr.out["V"]), lw=0.7, label=label)
ax.set_xlim(s.t1 - 2, s.t1)
ax.set_xlabel("t (s)")
ax.set_ylabel("V (V)")
ax.legend()
plt.show()
