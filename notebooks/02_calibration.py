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
# # 02 - Calibrating gamma and beta by gradient descent through a spectral loss
#
# The paper fits gamma and beta by minimising a loss between measured and simulated spectra
# (Sec. 3.1). feh_jax does it with a loss designed for gradient descent (see
# `feh_jax/_loss.py`) and Levenberg-Marquardt with forward-mode Jacobians.

# %%
import os
import numpy as np
import jax, jax.numpy as jnp, equinox as eqx
import matplotlib.pyplot as plt
import feh_jax as fj
fj.enable_compilation_cache()  # compiled programs kept in ~/.cache/feh_jax for the next session

FAST = os.environ.get("FEH_JAX_FAST") == "1"
model, table = fj.default_model(), fj.default_table()
t, w = fj.reconstructed_record()
record = fj.Record(t=t, w=w, U=0.63, name="reconstructed Fig. 4 (not measured)")
settings, sim = fj.LossSettings(), fj.SimSettings()
target = fj.make_target(record, settings)

# %% [markdown]
# ## The loss landscape over (gamma, beta)
# One vmapped batch of simulations over the grid; beta stays below its divergence value.

# %%
n = 4 if FAST else 13
gammas = np.linspace(0.03, 0.095, n)
bdiv = float(fj.divergence_beta(model, table, 0.63))
betas = np.linspace(1.5, 0.995 * bdiv, n)
ts, mask = sim.times()

def loss_at(g, b):
    m = eqx.tree_at(lambda h: (h.effects[1].gamma, h.effects[2].beta), model, (g, b))
    tr = fj.simulate(m, 0.63, table, ts=ts, w0=float(target.amplitude), adaptive=False,
                     dt=sim.dt, throw=False)
    feats = fj.spectral_features(ts, tr.w, settings, mask=mask)
    return jnp.where(tr.result == 0, fj.spectral_loss(feats, target, settings)[0], jnp.nan)

G, B = np.meshgrid(gammas, betas, indexing="ij")
L = np.asarray(jax.jit(jax.vmap(loss_at))(jnp.asarray(G.ravel()), jnp.asarray(B.ravel()))).reshape(G.shape)
fig, ax = plt.subplots(figsize=(6, 4))
cs = ax.contourf(G, B, np.log10(L), 20)
plt.colorbar(cs, label="log10 loss")
ax.plot(0.0626, 3.11, "r*", ms=12, label="paper")
ax.set_xlabel("gamma"); ax.set_ylabel("beta"); ax.legend(); plt.show()

# %% [markdown]
# ## Calibrate from a start 50 % off in gamma and at half of beta

# %%
start = eqx.tree_at(lambda h: (h.effects[1].gamma, h.effects[2].beta), model, (0.0939, 1.555))
res = fj.calibrate(start, record, free=("gamma", "beta"), table=table, progress=False)
print(res.parameters, "+/-", res.uncertainty)
print("paper: gamma = 0.0626, beta = 3.11;", res.message)
print("frequency error %.3e, amplitude error %.3e" % (res.records[0]["frequency_error"],
                                                     res.records[0]["amplitude_error"]))
plt.semilogy(res.history, "k.-"); plt.xlabel("iteration"); plt.ylabel("loss"); plt.show()


# %% [markdown]
# ## m and beta: one record cannot separate them, several flow speeds can

# %%
def synth(U):
    tr = fj.simulate(model, U, table, t1=55.0, fs=60.0, w0=8e-3)
    tt, ww = np.asarray(tr.t), np.asarray(tr.w)
    return fj.Record(t=tt[tt >= 10] - 10, w=ww[tt >= 10], U=U, name=f"U={U}")

speeds = (0.61, 0.63) if FAST else (0.58, 0.61, 0.63)
recs = [synth(U) for U in speeds]
# (the tests check this identifiability result with three records; FAST keeps two)
m_start = eqx.tree_at(lambda h: h.vi.m, model, model.vi.m * 1.01)
one = fj.calibrate(m_start, recs[-1], free=("m", "beta"), table=table, progress=False)
many = fj.calibrate(m_start, fj.Campaign("several U", tuple(recs)), free=("m", "beta"), table=table, progress=False)
for name, r in (("one record", one), (f"{len(recs)} records", many)):
    print(f"{name}: corr(m, beta) = {r.correlation['matrix'][0][1]:+.5f}, std(m) = {r.uncertainty['m']:.2e} kg")
