"""Inference of the values the paper leaves out, with the project's own simulator.

Run it as `python scripts/infer_defaults.py` (or `feh-jax infer-defaults`); it rewrites
`feh_jax/data/`. What is inferred, and from what:

1. **Beam width** $b$: the width whose Appendix A solution reproduces Table A1
   ([`infer_beam_width`][]); the nominal 50 mm is used.
2. **Equivalent beam** $E, \\rho, h$: Appendix A at $b$ = 50 mm ([`equivalent_beam`][]).
3. **Force table**: [`coefficient_table`][] with $C_{D0} = 2.3$ and $C_{L,max}$ = 0.5.
4. **VI mass $m$ and lift saturation angle $\\alpha_s$**: Newton's method (finite-difference
   Jacobian in log variables) on the two conditions that the paper's model, at the paper's
   $\\gamma = 0.0626$, $\\beta = 3.11$ and $U_\\infty$ = 0.63 m/s, oscillate at
   f = 3.6 Hz with a fundamental amplitude a = 8.9 mm (Sec. 2.4).
5. **Reconstructed record** of Fig. 4: the fitted sine plus 0.2 mm Gaussian noise, 45 s at
   60 frames/s, seed 2023. Labelled reconstructed everywhere: it is not measured data.
"""

from __future__ import annotations

import csv
import json
import os
import time

import numpy as np

from ._defaults import PAPER, U_DEFAULT, coefficient_table
from ._effects import AxialTipForce, FluidBeamPosition, FluidBeamVelocity
from ._equivalent_beam import EquivalentBeamProblem, equivalent_beam, infer_beam_width
from ._model import Fluid, Harvester, VibrationInducer
from ._params import save_params
from ._simulate import simulate
from ._spectra import oscillation

__all__ = ["paper_model", "measure", "infer_defaults"]


def paper_model(
    beam, m, gamma=PAPER["gamma"], beta=PAPER["beta"], D=0.016, span=0.05, rho_f=1000.0, n_modes=1
) -> Harvester:
    """The paper's model: base + `axial_tip_force` + `fluid_beam_velocity` + `fluid_beam_position`."""
    return Harvester(
        beam=beam,
        vi=VibrationInducer(m=m, D=D, span=span),
        fluid=Fluid(rho_f=rho_f),
        effects=(AxialTipForce(), FluidBeamVelocity(gamma=gamma), FluidBeamPosition(beta=beta)),
        n_modes=n_modes,
    )


def measure(model, table, U=U_DEFAULT, t1=45.0, fs=200.0, w0=1e-3, discard=0.5) -> dict:
    """Simulate and summarise the steady oscillation ([`feh_jax.oscillation`][])."""
    traj = simulate(model, table, U, t1=t1, fs=fs, w0=w0)
    return oscillation(traj, discard)


def infer_defaults(
    out_dir=None,
    C_D0=2.3,
    C_Lmax=0.5,
    m0=3.7e-3,
    alpha_s0=7.0,
    U=U_DEFAULT,
    record_fs=60.0,
    record_T=45.0,
    noise_m=2e-4,
    seed=2023,
    iters=12,
    log=print,
) -> dict:
    """Infer the defaults and write them to `out_dir` (default: the package's data folder).

    **Returns:** the provenance dict that is also written as `provenance.json`.
    """
    t_start = time.perf_counter()
    if out_dir is None:
        out_dir = os.path.join(os.path.dirname(__file__), "data")
    os.makedirs(out_dir, exist_ok=True)

    b_fit, b_misfit = infer_beam_width()
    log(
        f"beam width reproducing Table A1: b = {float(b_fit) * 1e3:.2f} mm "
        f"(RMS misfit {float(b_misfit):.2e}); using the nominal 50 mm"
    )
    problem = EquivalentBeamProblem(b=0.05)
    beam, info = equivalent_beam(problem)
    log(
        f"equivalent beam: E = {float(beam.E) / 1e9:.2f} GPa, rho = {float(beam.rho):.1f} kg/m3, "
        f"h = {float(beam.h) * 1e3:.4f} mm, omega10 = {float(beam.omega10):.3f} rad/s"
    )

    target = np.log([PAPER["frequency_Hz"], PAPER["amplitude_m"]])

    def residual(p):
        m, a_s = np.exp(p)
        table = coefficient_table(C_D0, C_Lmax, a_s, D=0.016, span=0.05)
        r = measure(paper_model(beam, m), table, U)
        return np.log([r["frequency_Hz"], r["amplitude_m"]]) - target, r

    p = np.log([m0, alpha_s0])
    history = []
    for k in range(iters):
        r0, summary = residual(p)
        history.append(
            {
                "m": float(np.exp(p[0])),
                "alpha_s_deg": float(np.exp(p[1])),
                "frequency_Hz": summary["frequency_Hz"],
                "amplitude_m": summary["amplitude_m"],
            }
        )
        log(
            f"  iter {k}: m = {np.exp(p[0]) * 1e3:.4f} g, alpha_s = {np.exp(p[1]):.4f} deg -> "
            f"f = {summary['frequency_Hz']:.5f} Hz, a = {summary['amplitude_m'] * 1e3:.4f} mm"
        )
        if np.max(np.abs(r0)) < 1e-6:
            break
        h = 1e-4
        J = np.stack([(residual(p + h * e)[0] - r0) / h for e in np.eye(2)], axis=1)
        step = np.linalg.solve(J, -r0)
        p = p + np.clip(step, -0.05, 0.05)  # the limit cycle is stiff in m: small steps
    m_fit, a_s_fit = (float(v) for v in np.exp(p))

    table = coefficient_table(C_D0, C_Lmax, a_s_fit, D=0.016, span=0.05)
    model = paper_model(beam, m_fit)
    final = measure(model, table, U)

    notes = {
        "notes": "Embedded default written by scripts/infer_defaults.py; SI units. "
        "beam: Appendix A equivalent beam at b = 50 mm. vi.m: fitted so that the "
        "paper's gamma, beta give f = 3.6 Hz, a = 8.9 mm at U = 0.63 m/s."
    }
    save_params(model, os.path.join(out_dir, "params.json"), extra=notes)
    table.to_csv(os.path.join(out_dir, "force_table.csv"))

    rng = np.random.default_rng(seed)
    t = np.arange(int(round(record_T * record_fs)) + 1) / record_fs
    w = PAPER["amplitude_m"] * np.sin(2 * np.pi * PAPER["frequency_Hz"] * t)
    w = w + noise_m * rng.standard_normal(t.shape)
    with open(os.path.join(out_dir, "reconstructed_fig4.csv"), "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(["t", "w"])
        for ti, wi in zip(t, w, strict=True):
            wr.writerow([f"{ti:.6f}", f"{wi:.9e}"])

    prov = {
        "beam_width_fit_m": float(b_fit),
        "beam_width_fit_rms_misfit": float(b_misfit),
        "beam_width_used_m": 0.05,
        "equivalent_beam": {
            "E": float(beam.E),
            "rho": float(beam.rho),
            "h": float(beam.h),
            "kkt_residual": float(info["kkt_residual"]),
        },
        "force_table": {
            "C_D0": C_D0,
            "C_Lmax": C_Lmax,
            "alpha_s_deg": a_s_fit,
            "drag_law": "C_D0*(1+cos(alpha))/2",
            "lift_law": "C_Lmax*tanh(alpha/alpha_s)",
            "reference_area_m2": 0.016 * 0.05,
        },
        "U_default": U,
        "vi_mass_kg": m_fit,
        "fit_history": history,
        "model_at_paper_parameters": final,
        "reconstructed_record": {
            "file": "reconstructed_fig4.csv",
            "kind": "reconstructed, not measured",
            "amplitude_m": PAPER["amplitude_m"],
            "frequency_Hz": PAPER["frequency_Hz"],
            "fs_Hz": record_fs,
            "duration_s": record_T,
            "noise_std_m": noise_m,
            "seed": seed,
        },
        "wall_time_s": time.perf_counter() - t_start,
    }
    with open(os.path.join(out_dir, "provenance.json"), "w") as fh:
        json.dump(prov, fh, indent=2)
        fh.write("\n")
    log(
        f"m = {m_fit * 1e3:.4f} g, alpha_s = {a_s_fit:.4f} deg: f = {final['frequency_Hz']:.5f} Hz, "
        f"a = {final['amplitude_m'] * 1e3:.4f} mm; wrote {out_dir}"
    )
    return prov
