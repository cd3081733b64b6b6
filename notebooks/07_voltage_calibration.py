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
# # 07 - Calibrating on the voltage, and a load sweep
#
# A harvester rig records the voltage across its load, rarely the tip. Here the records
# are generated from a model whose patch coupling $\Gamma$, capacitance $C_p$ and fluid
# damping $\gamma$ are hidden (10 %, -8 % and 6 % off the defaults) with 2 % noise, and
# the defaults are calibrated on them: first on `V` alone at four speeds and a known
# load, then on a sweep of loads at one speed, whose fitted power curve gives the optimum
# load with its uncertainty. `FEH_JAX_FAST=1` (set by the tests) shortens every run.

# %%
import os

import matplotlib.pyplot as plt
import numpy as np

import feh_jax as fj

# %matplotlib inline

FAST = os.environ.get("FEH_JAX_FAST") == "1"
table = fj.default_table()
T = 20.0 if FAST else 30.0  # record length (s)
sim = fj.SimSettings(transient=2.0, window=5.0) if FAST else fj.SimSettings()
R_LOAD = 5e5  # ohm
HIDDEN = {
    "electrical.Gamma": 1.1,
    "electrical.C_p": 0.92,
    "effects.fluid_beam_velocity.gamma": 1.06,
}


def hidden(R):
    m = fj.default_piezo_model(R)
    for k, f in HIDDEN.items():
        m = m.set(k, f * float(m.get(k)))
    return m


def voltage_records(speeds, loads, noise=0.02, seed=0):
    """`t,V` records as a rig writes them: 10 s of transient cut, 50 Hz, white noise."""
    rng = np.random.default_rng(seed)
    recs = []
    for U in speeds:
        for R in loads:
            m = hidden(R)
            tr = fj.simulate(m, U, table, t1=10.0 + T, fs=50.0, w0=6e-3)
            t = np.asarray(tr.t)
            V = np.asarray(fj.observe_channel(m, tr, "V"))[t >= 10.0]
            V = V + noise * np.std(V) * np.sqrt(2) * rng.standard_normal(V.size)
            recs.append(fj.Record(t=t[t >= 10.0] - 10.0, w=None, U=U, channels={"V": V},
                                  R=R, name=f"U{U:.2f}_R{R:.0e}"))  # fmt: skip
    return fj.Campaign("voltage", tuple(recs))


# %% [markdown]
# ## Voltage only, at a known load
#
# Each record holds `t` and `V`; the campaign gives its load `R`. The calibration compares
# the frequency, amplitude and offset of the simulated voltage with the record's, weighted
# by the record's own noise, and judges the fit with the same adequacy test as a tip record.

# %%
speeds = (0.6, 0.64) if FAST else (0.58, 0.6, 0.62, 0.64)
camp = voltage_records(speeds, [R_LOAD])
free = ("gamma", "Gamma", "C_p")
res = fj.calibrate(fj.default_piezo_model(R_LOAD), camp, table, free=free, sim=sim, progress=False)
truth = hidden(R_LOAD)
for k in free:
    v, s, t = res.parameters[k], res.uncertainty[k], float(truth.get(truth.resolve(k)))
    print(f"{k:6s} {v: .5e} +- {s:.2e}   hidden {t: .5e}   ({v / t - 1:+.2%})")
a = res.adequacy
print(f"chi2 = {a['chi2']:.3g} on {a['dof']} dof, p = {a['p_value']:.3g}: {a['status']}")

# %% [markdown]
# ## A load sweep at one speed
#
# Records at one speed and several loads form one campaign. After the fit, the model's mean
# power into the load $P(R) = \overline{V^2}/R$ gives the optimum load; its σ comes from the
# fit's covariance. The measured powers are $\overline{V^2}/R$ of each record, less the noise.

# %%
loads = [1e5, 2e6] if FAST else [1e5, 2.5e5, 5e5, 1e6, 2e6]
sweep_camp = voltage_records([0.62], loads, seed=2)
fit = fj.calibrate(
    fj.default_piezo_model(R_LOAD), sweep_camp, table, free=free, sim=sim, progress=False
)
s = fit.load_sweep
print(f"optimum load {s['optimal_load_ohm']:.4g} +- {s['sigma']:.2g} ohm at U = {s['U']} m/s")

fig, ax = plt.subplots(figsize=(6, 3.5))
ax.loglog(s["R_ohm"], np.array(s["P_model_W"]) * 1e3, "-", label="fitted model")
ax.loglog([p["R_ohm"] for p in s["measured"]], [p["P_W"] * 1e3 for p in s["measured"]], "o",
          label="measured $\\overline{V^2}/R$")  # fmt: skip
ax.axvline(s["optimal_load_ohm"], color="k", ls=":", label="optimum")
ax.set_xlabel("load R (ohm)")
ax.set_ylabel("power into the load (mW)")
ax.legend()
plt.show()
