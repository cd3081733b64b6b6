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
# # 04 - The discrepancy workflow: the paper's story, found from data
#
# Sciortino et al. argue that the "commonly employed" model, the beam driven by the VI's
# quasi-steady forces alone, cannot explain the measured motion, and add a direct fluid-beam
# action (Eq. 14). Here `feh_jax.diagnose` is given only the record and the VI-only model,
# and has to find that out.
#
# The record is the *reconstructed* Fig. 4 record (a = 8.9 mm, f = 3.6 Hz, 0.2 mm noise; not
# measured data).

# %%
import os
import numpy as np
import jax.numpy as jnp
import matplotlib.pyplot as plt
from IPython.display import Image, display
import feh_jax as fj
fj.enable_compilation_cache()  # compiled programs kept in ~/.cache/feh_jax for the next session
from feh_jax import plots

FAST = os.environ.get("FEH_JAX_FAST") == "1"
# The reconstructed record is a fitted sine plus noise: frequency, amplitude and offset are
# all it carries (its harmonics were not reconstructed), so only they enter chi^2.
carried = ("log_frequency", "log_amplitude", "offset")
settings = (fj.DiagnoseSettings(transient=2.0, window=6.0, features=carried) if FAST
            else fj.DiagnoseSettings(features=carried))
table = fj.default_table()
paper = fj.default_model()
vi_only = paper.without_effect("fluid_beam_velocity").without_effect("fluid_beam_position")
t, w = fj.reconstructed_record()
record = fj.Record(t=t, w=w, U=fj.U_DEFAULT, name="reconstructed Fig. 4")

# %% [markdown]
# ## 1. The VI-only model against the record

# %%
tr = fj.simulate(vi_only, fj.U_DEFAULT, table, t1=20.0, fs=100.0, w0=8.9e-3)
o = fj.oscillation(tr)
h = record.harmonic()
print(f"record : f = {h['frequency_Hz']:.3f} Hz, a = {h['amplitude_m']*1e3:.2f} mm")
print(f"VI-only: f = {o['frequency_Hz']:.3f} Hz, a = {o['amplitude_m']*1e3:.2f} mm")
fig, ax = plt.subplots(figsize=(8, 2.6))
ax.plot(t[t < 3], w[t < 3] * 1e3, "k.", ms=2, label="record")
ax.plot(np.asarray(tr.t)[-300:] - np.asarray(tr.t)[-300], np.asarray(tr.w)[-300:] * 1e3, "r-", label="VI-only model")
ax.set_xlabel("t (s)"); ax.set_ylabel("w (mm)"); ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1), frameon=False); plt.show()

# %% [markdown]
# ## 2. Diagnose: locate, score, name, repeat
# Each round recalibrates every candidate effect of the library together (one vmapped
# Levenberg-Marquardt) and scores it by the BIC, with the record's own window-to-window
# scatter as the noise scale.

# %%
d = fj.diagnose(vi_only, record, table, settings=settings, progress=False)
print(d.verdict)
print()
print("where the calibrated VI-only model disagrees (chi^2 by feature):")
for k, v in d.disagreement["chi2_by_feature"].items():
    print(f"  {k:14s} {v:12.4g}")
for r in d.candidates:
    print(f"round {r['round']}: " + ", ".join(f"{s['effect']} {s['score']:.3g}" for s in r["scores"]))

# %% [markdown]
# ## 3. The named effects, with their uncertainty and evidence

# %%
for s in d.steps:
    c = ", ".join(f"{k} = {v:.4g} +- {s['uncertainty_final'][k]:.2g}" for k, v in s["coefficients_final"].items())
    print(f"{s['effect']}: {c}")
    print(f"   evidence: {s['evidence']['signature']}; largest chi^2 drop in {s['evidence']['largest_reduction']}")
    print(f"   chi^2 {s['loss_before']:.4g} -> {s['loss_after']:.4g}; indistinguishable from {s['indistinguishable_from']}")
    if "discriminating_measurement" in s:
        m = s["discriminating_measurement"]
        for partner, v in m["partners"].items():
            print(f"   -> {partner}: {v['note']}")
        for name, p in m["predictions"].items():
            print(f"      {name}: f = {p['frequency_Hz']:.3f} Hz, a = {p['amplitude_m']*1e3:.2f} mm at U = {m['U']:.3f} m/s")

# %% [markdown]
# ## 4. The shrinking gap

# %%
os.makedirs("out_04", exist_ok=True)
for p in plots.diagnosis_figures(d, "out_04"):
    pass
for name in ("gap.png", "spectra.png"):
    display(Image(filename=os.path.join("out_04", name)))

# %% [markdown]
# ## 5. `fluid_beam_position` against `added_mass`: plausibility at one speed, data at two
# With a single U, a softer beam and a heavier tip both lower the frequency. An added mass
# can match the record's frequency only with a mass far beyond its declared plausible bound
# (`fj.AddedMass.meta`), so the workflow refuses it, and says so, instead of naming it. A
# record at a second speed lets the data decide as well: the β term scales with U², a mass
# does not. The second record is at the table's lowest speed (generated from the paper's
# model, standing in for the flume).

# %%
r0 = {s["effect"]: s for s in d.candidates[0]["scores"]}
am, fbp = r0["added_mass"], r0["fluid_beam_position"]
print(f"one speed: added_mass would need m_a = {am['coefficients']['m_a'] * 1e3:.0f} g "
      f"(bound {fj.AddedMass.meta['m_a'].bounds[1] * 1e3:.0f} g): plausible = {am['plausible']}; "
      f"BIC drop {am['score']:.4g} against {fbp['score']:.4g} for fluid_beam_position")
# The notebook is also the test of this case (it runs in the test suite).
assert not am["nameable"] and not am["plausible"] and d.steps[0]["effect"] == "fluid_beam_position"
U_new = float(table.U[0])
extra = fj.synthetic_campaign(paper, table, (U_new,), T=20.0 if FAST else 45.0, fs=60.0, noise=2e-4, seed=4)
both = fj.Campaign(name="two speeds", records=(record,) + extra.records)
# FAST (the tests) tries only the terms in question; the full run tries every candidate.
cands = ("fluid_beam_velocity", "fluid_beam_position", "added_mass") if FAST else None
d2 = fj.diagnose(vi_only, both, table, settings=settings, candidates=cands, progress=False)
print(d2.verdict)
r0b = {s["effect"]: s for s in d2.candidates[0]["scores"]}
print(f"two speeds: BIC drop {r0b['fluid_beam_position']['score']:.4g} (fluid_beam_position) "
      f"against {r0b['added_mass']['score']:.4g} (added_mass)")
# With the second speed the data separate the pair by far more than the BIC threshold.
assert d2.steps[0]["effect"] == "fluid_beam_position"
assert r0b["fluid_beam_position"]["score"] - r0b["added_mass"]["score"] > 10

# %% [markdown]
# ## 6. An effect the library lacks: the user writes it and offers it as a candidate
# Suppose the flume's pump shakes the rig at a fixed 5 Hz. No effect of the library does
# that: vortex shedding also puts a line into the spectrum, but at St U / D, which moves with
# the speed. The records below are generated with such a forcing, at three speeds. The
# library alone cannot explain them: its closest term, vortex shedding, is named, and the
# report says that the data are still not explained, and where (the lines it cannot place).
# The user then writes the effect the report points to as a
# subclass of `fj.AbstractEffect` (a name, its coefficients, float fields and a `force`;
# metadata is optional) and passes an instance among the candidates; its field values are
# the starts, read off the report's line.

# %%
class PumpVibration(fj.AbstractEffect):
    """A tip force F_p sin(2 pi f_p t) (N, Hz) that does not depend on the flow."""

    name = "pump_vibration"
    coefficients = ("F_p", "f_p")
    signature = "an extra line at one frequency in every record, whatever U"
    F_p: float = 0.0
    f_p: float = 0.0

    def force(self, ctx):
        # The generalised force of a tip force on each mode is its tip value times the force.
        return self.F_p * jnp.sin(2.0 * jnp.pi * self.f_p * ctx.t) * ctx.modal.z_tip


hidden = paper.with_effect(PumpVibration(F_p=3e-3, f_p=5.0))
flume = fj.synthetic_campaign(hidden, table, (0.567, 0.60, 0.63), T=20.0 if FAST else 30.0,
                              fs=60.0, noise=2e-4, seed=5)
lines = fj.DiagnoseSettings(transient=2.0, window=6.0, max_effects=1) if FAST else fj.DiagnoseSettings()
# FAST (the tests) tries the closest library terms only; the full run tries every one.
lib = (("vortex_shedding", "cubic_stiffness") if FAST
       else tuple(c for c in fj.CANDIDATES if c not in paper.effect_names))
d_lib = fj.diagnose(paper, flume, table, settings=lines, candidates=lib, progress=False)
print("library only:", d_lib.verdict)
print()
d_user = fj.diagnose(paper, flume, table, settings=lines, progress=False,
                     candidates=[*lib, PumpVibration(F_p=1.5e-3, f_p=4.9)])
print("with the user's effect:", d_user.verdict)
step = d_user.steps[0]
for c in PumpVibration.coefficients:
    print(f"{c} = {step['coefficients_final'][c]:.4g} +- {step['uncertainty_final'][c]:.2g}")
# The notebook is also the test of this case.
assert not d_lib.adequacy["explained"]
assert d_user.named_effects == ["pump_vibration"] and d_user.adequacy["explained"]
assert abs(step["coefficients_final"]["f_p"] / 5.0 - 1) < 0.01

# %% [markdown]
# ## 7. Nobody wrote the effect: discovery
# Without the user's class, `discover=True` takes over where the library stops. It adds a
# learned tip force F(w, dw, U, t) to the library's best model, a small network plus a
# Fourier term at each spectral line that no modelled motion explains (its phase free per
# record: a record's time origin is arbitrary), and trains it through the ODE on the same
# features. Then it samples the learned force along the fitted trajectories, regresses it
# sparsely on a library of closed forms (polynomials, |dw| dw, tanh(dw/v), U-scalings,
# sin/cos at the lines), refits the chosen terms through the ODE and keeps a term only when
# it is significant and lowers chi^2. Each kept term is a NumPy expression in
# `diagnosis.json` and an `AbstractEffect` class in `discovered_effects.py`.

# %%
found = fj.diagnose(paper, flume, table, settings=lines, candidates=lib, progress=False,
                    discover=fj.DiscoverSettings(steps=80) if FAST else True)
print(found.verdict)
for term in found.discovered:
    print(term["expression"], " sigma:", {k: f"{v:.2g}" for k, v in term["sigma"].items()})
fig = plots.discovery_figure(found)
plt.show()
assert found.discovery["library_adequacy"]["status"] == "not explained"
