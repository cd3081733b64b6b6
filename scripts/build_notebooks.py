"""Write the notebooks in notebooks/ from the cell sources below (keeps them diff-able).

Each notebook reads FEH_JAX_FAST=1 (set by the tests) to run with short settings.
"""

from pathlib import Path

import nbformat as nbf

HERE = Path(__file__).resolve().parent.parent / "notebooks"


def notebook(cells):
    nb = nbf.v4.new_notebook()
    nb.metadata["kernelspec"] = {
        "name": "python3",
        "display_name": "Python 3",
        "language": "python",
    }
    nb.cells = [
        nbf.v4.new_markdown_cell(c[3:]) if c.startswith("md:") else nbf.v4.new_code_cell(c)
        for c in cells
    ]
    return nb


NB01 = [
    """md:# 01 - Reproducing Sciortino, Lombardi & Prestininzi (2023) with feh_jax

The paper's model (Eq. 12 with Eq. 14) on the embedded default data. The data are
*representative*, not the authors' (they published neither the CFD table nor the VI mass):
`scripts/infer_defaults.py` infers them in the open, and the README lists every source.""",
    """import os
import dataclasses
import numpy as np
import matplotlib.pyplot as plt
import feh_jax as fj
from feh_jax import plots

FAST = os.environ.get("FEH_JAX_FAST") == "1"
T = 12.0 if FAST else 45.0""",
    """md:## Appendix A: the equivalent homogeneous beam
Minimise Eq. A1 under Eqs. A2-A3 with Lagrange multipliers (Eq. A4), differentiably in JAX.""",
    """beam, info = fj.equivalent_beam()
print(f"E = {float(beam.E)/1e9:.2f} GPa (Table A1: 234), rho = {float(beam.rho):.0f} kg/m3 (7171), "
      f"h = {float(beam.h)*1e3:.4f} mm (0.316); KKT residual {float(info['kkt_residual']):.1e}")
b_fit, misfit = fj.infer_beam_width()
print(f"beam width that reproduces Table A1: {float(b_fit)*1e3:.2f} mm -> the nominal 50 mm")""",
    """md:## Modes and Galerkin constants (Eq. 13)""",
    """model = fj.default_model()
table = fj.default_table()
for k, v in model.galerkin().items():
    print(f"{k:>8s} = {v:.6g}")
xi = np.linspace(0, 1, 200)
fig, ax = plt.subplots(figsize=(6, 3))
for lam in fj.cantilever_roots(3):
    ax.plot(xi, fj.mode_shape(xi, lam), label=f"lambda = {lam:.4f}")
ax.set_xlabel("x / L"); ax.set_ylabel("z_i"); ax.legend(); plt.show()""",
    """md:## One mode is enough: the tip-mass frequency against the exact root
Galerkin with N modes converges to the root of
$1 + \\cos\\lambda\\cosh\\lambda + \\mu\\lambda(\\cos\\lambda\\sinh\\lambda - \\sin\\lambda\\cosh\\lambda) = 0$.""",
    """mu = float(model.vi.m / (model.beam.rhoS * model.beam.L))
exact = float(model.beam.a) * (fj.tip_mass_root(mu) / float(model.beam.L))**2
for n in (1, 2, 3, 5):
    md = dataclasses.replace(model, effects=(), n_modes=n).modal()
    w = np.sqrt(np.min(np.linalg.eigvals(np.linalg.solve(md.M, md.K)).real))
    print(f"N = {n}: omega_1 = {w:.4f} rad/s, error {w/exact-1:+.2e}")""",
    """md:## The recorded oscillation (Fig. 4, reconstructed) and the model at the paper's gamma, beta""",
    """t_rec, w_rec = fj.reconstructed_record()
plots.fig4_record(t_rec, w_rec); plt.show()
traj = fj.simulate(model, table, fj.U_DEFAULT, t1=T, fs=200.0)
osc = fj.oscillation(traj)
print(f"model: f = {osc['frequency_Hz']:.4f} Hz (paper 3.6), a = {osc['amplitude_m']*1e3:.3f} mm (8.9), "
      f"max |alpha_r| = {osc['max_abs_alpha_r_deg']:.1f} deg (< 20), max rotation {osc['max_tip_rotation_deg']:.1f} deg")
plots.fig5_comparison(t_rec, w_rec, np.asarray(traj.t), np.asarray(traj.w)); plt.show()""",
    """md:## The "commonly employed approach": the VI alone
Without the direct fluid-beam terms the harvester gallops at its structural frequency, far
from the record.""",
    """base = dataclasses.replace(model, effects=())
tb = fj.simulate(base, table, fj.U_DEFAULT, t1=T, fs=200.0)
ob = fj.oscillation(tb)
print(f"VI only: f = {ob['frequency_Hz']:.2f} Hz, a = {ob['amplitude_m']*1e3:.2f} mm")
plots.fig5_comparison(t_rec, w_rec, np.asarray(tb.t), np.asarray(tb.w), mod_label="VI-only model"); plt.show()""",
    """md:## Power transfers (Sec. 3.2, Fig. 7)""",
    """bal = fj.power_balance(traj)
print(f"P_f->b = {bal['P_f_to_b_W']*1e3:.4f} mW, P_f->VI = {bal['P_f_to_VI_W']*1e3:.4f} mW, "
      f"balance error {bal['relative_error']:.2e} (paper: 4 %)")
plots.fig7_power(traj, bal); plt.show()""",
]


NB02 = [
    """md:# 02 - Calibrating gamma and beta by gradient descent through a spectral loss

The paper fits gamma and beta by minimising a loss between measured and simulated spectra
(Sec. 3.1). feh_jax does it with a loss designed for gradient descent (see
`feh_jax/_loss.py`) and Levenberg-Marquardt with forward-mode Jacobians.""",
    """import os
import numpy as np
import jax, jax.numpy as jnp, equinox as eqx
import matplotlib.pyplot as plt
import feh_jax as fj

FAST = os.environ.get("FEH_JAX_FAST") == "1"
model, table = fj.default_model(), fj.default_table()
t, w = fj.reconstructed_record()
record = fj.Record(t=t, w=w, U=0.63, name="reconstructed Fig. 4 (not measured)")
settings, sim = fj.LossSettings(), fj.SimSettings()
target = fj.make_target(record, settings)""",
    """md:## The loss landscape over (gamma, beta)
One vmapped batch of simulations over the grid; beta stays below its divergence value.""",
    """n = 4 if FAST else 13
gammas = np.linspace(0.03, 0.095, n)
bdiv = float(fj.divergence_beta(model, table, 0.63))
betas = np.linspace(1.5, 0.995 * bdiv, n)
ts, mask = sim.times()

def loss_at(g, b):
    m = eqx.tree_at(lambda h: (h.effects[1].gamma, h.effects[2].beta), model, (g, b))
    tr = fj.simulate(m, table, 0.63, ts=ts, w0=float(target.amplitude), adaptive=False,
                     dt=sim.dt, throw=False)
    feats = fj.spectral_features(ts, tr.w, settings, mask=mask)
    return jnp.where(tr.result == 0, fj.spectral_loss(feats, target, settings)[0], jnp.nan)

G, B = np.meshgrid(gammas, betas, indexing="ij")
L = np.asarray(jax.jit(jax.vmap(loss_at))(jnp.asarray(G.ravel()), jnp.asarray(B.ravel()))).reshape(G.shape)
fig, ax = plt.subplots(figsize=(6, 4))
cs = ax.contourf(G, B, np.log10(L), 20)
plt.colorbar(cs, label="log10 loss")
ax.plot(0.0626, 3.11, "r*", ms=12, label="paper")
ax.set_xlabel("gamma"); ax.set_ylabel("beta"); ax.legend(); plt.show()""",
    """md:## Calibrate from a start 50 % off in gamma and at half of beta""",
    """start = eqx.tree_at(lambda h: (h.effects[1].gamma, h.effects[2].beta), model, (0.0939, 1.555))
res = fj.calibrate(start, record, free=("gamma", "beta"), table=table, progress=False)
print(res.parameters, "+/-", res.uncertainty)
print("paper: gamma = 0.0626, beta = 3.11;", res.message)
print("frequency error %.3e, amplitude error %.3e" % (res.records[0]["frequency_error"],
                                                     res.records[0]["amplitude_error"]))
plt.semilogy(res.history, "k.-"); plt.xlabel("iteration"); plt.ylabel("loss"); plt.show()""",
    """md:## m and beta: one record cannot separate them, several flow speeds can""",
    """def synth(U):
    tr = fj.simulate(model, table, U, t1=55.0, fs=60.0, w0=8e-3)
    tt, ww = np.asarray(tr.t), np.asarray(tr.w)
    return fj.Record(t=tt[tt >= 10] - 10, w=ww[tt >= 10], U=U, name=f"U={U}")

speeds = (0.61, 0.63) if FAST else (0.58, 0.61, 0.63)
recs = [synth(U) for U in speeds]
# (the tests check this identifiability result with three records; FAST keeps two)
m_start = eqx.tree_at(lambda h: h.vi.m, model, model.vi.m * 1.01)
one = fj.calibrate(m_start, recs[-1], free=("m", "beta"), table=table, progress=False)
many = fj.calibrate(m_start, fj.Campaign("several U", tuple(recs)), free=("m", "beta"), table=table, progress=False)
for name, r in (("one record", one), (f"{len(recs)} records", many)):
    print(f"{name}: corr(m, beta) = {r.correlation['matrix'][0][1]:+.5f}, std(m) = {r.uncertainty['m']:.2e} kg")""",
]

NB03 = [
    """md:# 03 - Sweeps over flow velocity and parameters (vmap), and linear stability""",
    """import os
import numpy as np
import matplotlib.pyplot as plt
import feh_jax as fj
from feh_jax import plots

FAST = os.environ.get("FEH_JAX_FAST") == "1"
model, table = fj.default_model(), fj.default_table()
n = 8 if FAST else 64
res = fj.sweep(model, table, U=np.linspace(0.55, 0.70, n), t1=15.0 if FAST else 30.0)
print({s: res.status.count(s) for s in set(res.status)})
print("onset:", res.onset_velocity, "(below range)" if res.onset_below_range else "",
      " divergence: %.4f m/s" % res.divergence_velocity)
plots.sweep_figure(res); plt.show()""",
    """md:## The rest eigenvalues against U
The gamma term is U-independent negative damping, so the rest position gallops at every
speed; static divergence comes where the beta term cancels the stiffness.""",
    """Us = np.linspace(0.5, 0.7, 41)
ev = np.array([np.asarray(fj.rest_eigenvalues(model, table, U)) for U in Us])
fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
ax[0].plot(Us, ev.real, "k."); ax[0].set_ylabel("Re (1/s)")
ax[1].plot(Us, np.abs(ev.imag) / (2 * np.pi), "k."); ax[1].set_ylabel("|Im| / 2 pi (Hz)")
for a in ax:
    a.axvline(res.divergence_velocity, color="r", ls="--"); a.set_xlabel("U (m/s)")
plt.show()""",
    """md:## A grid over U and beta in one call""",
    """g = fj.sweep(model, table, U=np.linspace(0.58, 0.64, 3 if FAST else 7),
             beta=np.linspace(2.6, 3.2, 3 if FAST else 7), t1=15.0)
F = g.frequency_Hz.reshape(g.grid_shape)
plt.imshow(F, origin="lower", aspect="auto",
           extent=[g.axes["beta"].min(), g.axes["beta"].max(), g.axes["U"].min(), g.axes["U"].max()])
plt.colorbar(label="frequency (Hz)"); plt.xlabel("beta"); plt.ylabel("U (m/s)"); plt.show()""",
]


NB04 = [
    """md:# 04 - The discrepancy workflow: the paper's story, found from data

Sciortino et al. argue that the "commonly employed" model, the beam driven by the VI's
quasi-steady forces alone, cannot explain the measured motion, and add a direct fluid-beam
action (Eq. 14). Here `feh_jax.diagnose` is given only the record and the VI-only model,
and has to find that out.

The record is the *reconstructed* Fig. 4 record (a = 8.9 mm, f = 3.6 Hz, 0.2 mm noise; not
measured data).""",
    """import os
import numpy as np
import matplotlib.pyplot as plt
from IPython.display import Image, display
import feh_jax as fj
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
record = fj.Record(t=t, w=w, U=fj.U_DEFAULT, name="reconstructed Fig. 4")""",
    """md:## 1. The VI-only model against the record""",
    """tr = fj.simulate(vi_only, table, fj.U_DEFAULT, t1=20.0, fs=100.0, w0=8.9e-3)
o = fj.oscillation(tr)
h = record.harmonic()
print(f"record : f = {h['frequency_Hz']:.3f} Hz, a = {h['amplitude_m']*1e3:.2f} mm")
print(f"VI-only: f = {o['frequency_Hz']:.3f} Hz, a = {o['amplitude_m']*1e3:.2f} mm")
fig, ax = plt.subplots(figsize=(8, 2.6))
ax.plot(t[t < 3], w[t < 3] * 1e3, "k.", ms=2, label="record")
ax.plot(np.asarray(tr.t)[-300:] - np.asarray(tr.t)[-300], np.asarray(tr.w)[-300:] * 1e3, "r-", label="VI-only model")
ax.set_xlabel("t (s)"); ax.set_ylabel("w (mm)"); ax.legend(); plt.show()""",
    """md:## 2. Diagnose: locate, score, name, repeat
Each round recalibrates every candidate effect of the library together (one vmapped
Levenberg-Marquardt) and scores it by the BIC, with the record's own window-to-window
scatter as the noise scale.""",
    """d = fj.diagnose(vi_only, record, table, settings=settings, progress=False)
print(d.verdict)
print()
print("where the calibrated VI-only model disagrees (chi^2 by feature):")
for k, v in d.disagreement["chi2_by_feature"].items():
    print(f"  {k:14s} {v:12.4g}")
for r in d.candidates:
    print(f"round {r['round']}: " + ", ".join(f"{s['effect']} {s['score']:.3g}" for s in r["scores"]))""",
    """md:## 3. The named effects, with their uncertainty and evidence""",
    """for s in d.steps:
    c = ", ".join(f"{k} = {v:.4g} +- {s['uncertainty_final'][k]:.2g}" for k, v in s["coefficients_final"].items())
    print(f"{s['effect']}: {c}")
    print(f"   evidence: {s['evidence']['signature']}; largest chi^2 drop in {s['evidence']['largest_reduction']}")
    print(f"   chi^2 {s['loss_before']:.4g} -> {s['loss_after']:.4g}; indistinguishable from {s['indistinguishable_from']}")
    if "discriminating_measurement" in s:
        m = s["discriminating_measurement"]
        for partner, v in m["partners"].items():
            print(f"   -> {partner}: {v['note']}")
        for name, p in m["predictions"].items():
            print(f"      {name}: f = {p['frequency_Hz']:.3f} Hz, a = {p['amplitude_m']*1e3:.2f} mm at U = {m['U']:.3f} m/s")""",
    """md:## 4. The shrinking gap""",
    """os.makedirs("out_04", exist_ok=True)
for p in plots.diagnosis_figures(d, "out_04"):
    pass
for name in ("gap.png", "spectra.png"):
    display(Image(filename=os.path.join("out_04", name)))""",
    """md:## 5. One speed cannot tell `fluid_beam_position` from `added_mass`
With a single U, a softer beam and a heavier tip both lower the frequency. The workflow
said so above and named the speed at which a record would separate them. Here we add a
record at that speed (generated from the paper's model, standing in for the flume) and
diagnose again.""",
    """pair = ("fluid_beam_position", "added_mass")
step = next(s for s in d.steps if s["effect"] in pair)
U_new = step["discriminating_measurement"]["U"]
# The notebook is also the test of this single-speed case (it runs in the test suite).
assert {"fluid_beam_position", "added_mass"} <= {step["effect"], *step["indistinguishable_from"]}
assert abs(U_new - fj.U_DEFAULT) > 1e-3 and step["discriminating_measurement"]["separation_sigma"] > 3
print(f"named {step['effect']}, indistinguishable from {step['indistinguishable_from']}; "
      f"a record at U = {U_new:.3f} m/s is asked for")
extra = fj.synthetic_campaign(paper, table, (U_new,), T=20.0 if FAST else 45.0, fs=60.0, noise=2e-4, seed=4)
both = fj.Campaign(name="two speeds", records=(record,) + extra.records)
# FAST (the tests) tries only the terms in question; the full run tries every candidate.
cands = ("fluid_beam_velocity", "fluid_beam_position", "added_mass") if FAST else None
d2 = fj.diagnose(vi_only, both, table, settings=settings, candidates=cands, progress=False)
print(d2.verdict)
for s in d2.steps:
    print(f"{s['effect']}: indistinguishable from {s['indistinguishable_from']}")
# With the second speed the pair is told apart: fluid_beam_position is named, and added_mass
# is no longer an equivalent of it. (A small added mass may still be named after it: the
# reconstructed record is a fitted sine, not a run of this model.)
fbp2 = next(s for s in d2.steps if s["effect"] == "fluid_beam_position")
assert "added_mass" not in fbp2["indistinguishable_from"]""",
]


def main():
    HERE.mkdir(exist_ok=True)
    books = {
        "01_reproduce_paper.ipynb": NB01,
        "02_calibration.ipynb": NB02,
        "03_sweeps.ipynb": NB03,
        "04_discrepancy_workflow.ipynb": NB04,
    }
    for name, cells in books.items():
        nbf.write(notebook(cells), HERE / name)
        print("wrote", HERE / name)


if __name__ == "__main__":
    main()
