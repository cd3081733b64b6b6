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
# # 03 - Sweeps over flow velocity and parameters (vmap), and linear stability

# %%
import os
import numpy as np
import matplotlib.pyplot as plt
import feh_jax as fj
fj.enable_compilation_cache()  # compiled programs kept in ~/.cache/feh_jax for the next session
from feh_jax import plots

FAST = os.environ.get("FEH_JAX_FAST") == "1"
model, table = fj.default_model(), fj.default_table()
n = 8 if FAST else 64
res = fj.sweep(model, np.linspace(0.55, 0.70, n), table, t1=15.0 if FAST else 30.0)
print({s: res.status.count(s) for s in set(res.status)})
print("onset:", res.onset_velocity, "(below range)" if res.onset_below_range else "",
      " divergence: %.4f m/s" % res.divergence_velocity)
plots.sweep_figure(res); plt.show()

# %% [markdown]
# ## The rest eigenvalues against U
# The gamma term is U-independent negative damping, so the rest position gallops at every
# speed; static divergence comes where the beta term cancels the stiffness.

# %%
Us = np.linspace(0.5, 0.7, 41)
ev = np.array([np.asarray(fj.rest_eigenvalues(model, U, table)) for U in Us])
fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
ax[0].plot(Us, ev.real, "k."); ax[0].set_ylabel("Re (1/s)")
ax[1].plot(Us, np.abs(ev.imag) / (2 * np.pi), "k."); ax[1].set_ylabel("|Im| / 2 pi (Hz)")
for a in ax:
    a.axvline(res.divergence_velocity, color="r", ls="--"); a.set_xlabel("U (m/s)")
plt.show()

# %% [markdown]
# ## A grid over U and beta in one call

# %%
g = fj.sweep(model, np.linspace(0.58, 0.64, 3 if FAST else 7), table,
             beta=np.linspace(2.6, 3.2, 3 if FAST else 7), t1=15.0)
F = g.frequency_Hz.reshape(g.grid_shape)
plt.imshow(F, origin="lower", aspect="auto",
           extent=[g.axes["beta"].min(), g.axes["beta"].max(), g.axes["U"].min(), g.axes["U"].max()])
plt.colorbar(label="frequency (Hz)"); plt.xlabel("beta"); plt.ylabel("U (m/s)"); plt.show()
