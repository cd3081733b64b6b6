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
6. **PZT patch** ([`infer_patch`][]): Gamma and C_p of the PI patch from PIC255 constants,
   its 2.05 g and the 50-mm width, written to `electrical.json` (not into `params.json`,
   whose mechanical model stays the paper's).
"""

from __future__ import annotations

import json
import os
import time

import numpy as np

from ._defaults import PAPER, U_DEFAULT, coefficient_table, default_model
from ._effects import AxialTipForce, FluidBeamPosition, FluidBeamVelocity
from ._equivalent_beam import EquivalentBeamProblem, equivalent_beam, infer_beam_width
from ._jsonio import write_csv, write_json
from ._model import Fluid, Harvester, VibrationInducer
from ._params import save_params
from ._piezo import (
    Electrical,
    coupling_vector,
    patch_coupling,
    plane_stress_constants,
    unimorph_section,
)
from ._simulate import simulate
from ._spectra import oscillation

__all__ = ["paper_model", "measure", "infer_defaults", "infer_patch"]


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
    traj = simulate(model, U, table, t1=t1, fs=fs, w0=w0)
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

    b_fit, b_misfit, beam, info = _equivalent_beam_step(log)
    m_fit, a_s_fit, history = _fit_mass_and_stall(beam, C_D0, C_Lmax, m0, alpha_s0, U, iters, log)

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

    _write_record(
        os.path.join(out_dir, "reconstructed_fig4.csv"), record_fs, record_T, noise_m, seed
    )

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
    prov["electrical"] = infer_patch(model, out_dir, log=log)
    write_json(os.path.join(out_dir, "provenance.json"), prov)
    log(
        f"m = {m_fit * 1e3:.4f} g, alpha_s = {a_s_fit:.4f} deg: f = {final['frequency_Hz']:.5f} Hz, "
        f"a = {final['amplitude_m'] * 1e3:.4f} mm; wrote {out_dir}"
    )
    return prov


# Physik Instrumente PIC255 (soft PZT) catalogue constants, as given in issue 11.
PIC255 = {"d31": -180e-12, "s11E": 16.1e-12, "eps33T_rel": 1750.0, "rho": 7800.0}
STEEL = {"E": 208e9, "rho": 7860.0, "h": 0.25e-3}  # Appendix A, Table A1
PATCH_MASS = 2.05e-3  # kg, Sec. 2.4
PATCH_H_NOMINAL = 0.2e-3  # m
PATCH_H_BAND = (0.1e-3, 0.3e-3)  # m


def _equivalent_beam_step(log):
    """`(b_fit, b_misfit, beam, info)`: the beam width that reproduces Table A1 (reported)
    and the Appendix A equivalent beam at the nominal 50 mm."""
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
    return b_fit, b_misfit, beam, info


def _fit_mass_and_stall(beam, C_D0, C_Lmax, m0, alpha_s0, U, iters, log):
    """`(m, alpha_s_deg, history)`: the VI mass and the lift's stall angle that give the
    paper's frequency and amplitude at `U` (Newton in log coordinates, steps clipped)."""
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
    return m_fit, a_s_fit, history


def _write_record(path, record_fs, record_T, noise_m, seed):
    """The reconstructed record of Fig. 4: the paper's sine plus Gaussian noise (CSV)."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(round(record_T * record_fs)) + 1) / record_fs
    w = PAPER["amplitude_m"] * np.sin(2 * np.pi * PAPER["frequency_Hz"] * t)
    w = w + noise_m * rng.standard_normal(t.shape)
    write_csv(path, ["t", "w"], ([f"{ti:.6f}", f"{wi:.9e}"] for ti, wi in zip(t, w, strict=True)))


def _patch(h_p, L=0.108, b_p=0.05, beam_L=None):
    """The patch of thickness `h_p` (m): length from the 2.05-g mass over the width `b_p`,
    Gamma and C_p from lamination theory on the steel, and the static tip deflection of the
    steel-plus-patch cantilever under the Appendix A load (patch at the clamp)."""
    k = plane_stress_constants(PIC255["d31"], PIC255["s11E"], PIC255["eps33T_rel"])
    length = PATCH_MASS / (PIC255["rho"] * b_p * h_p)
    sec = unimorph_section(STEEL["h"], STEEL["E"], h_p, k["Y_p"], b_p)
    c = patch_coupling(k["e31"], k["eps33S"], b_p, h_p, sec["h_pc"], length)
    # w_L = p int_0^L (L - x)^2 / YI(x) dx, exact for the two-segment cantilever
    EI_s = STEEL["E"] * b_p * STEEL["h"] ** 3 / 12
    lp = min(length, L)
    w_tip = 0.565 * ((L**3 - (L - lp) ** 3) / (3 * float(sec["YI"])) + (L - lp) ** 3 / (3 * EI_s))
    return {
        "h_p_m": h_p,
        "length_m": length,
        "h_pc_m": float(sec["h_pc"]),
        "Gamma_C": float(c["Gamma"]),
        "C_p_F": float(c["C_p"]),
        "static_tip_deflection_m": w_tip,
        **{k2: float(v) for k2, v in k.items()},
    }


def infer_patch(model=None, out_dir=None, amplitude_m=None, update_provenance=False, log=print):
    """Infer the PZT patch of the experiment and its open-circuit voltage, in the open.

    - PIC255 constants (issue 11) give $Y_p = 1/s_{11}^E$, $\\bar e_{31} = d_{31}/s_{11}^E$
      and $\\bar\\varepsilon_{33}^S$ ([`plane_stress_constants`][]).
    - The patch covers the 50-mm width; its 2.05 g then fix length x thickness. Its thickness
      is not published: 0.2 mm, PI's thin PIC255 plate and near the stiffest 2.05-g patch under
      the Appendix A static load (closest to the measured 7.7 mm), with 0.1-0.3 mm as the band
      (thicker patches are shorter and further from the measured deflection).
    - It starts at the clamp ($x_1 = 0$), where the strain is largest.
    - $h_{pc}$ by lamination theory on the 0.25-mm steel ([`unimorph_section`][]).
    - The open-circuit voltage amplitude of the recorded 8.9-mm motion follows kinematically,
      $V = \\theta_1 A_1/C_p$ with $A_1 = a/z_1(L)$ on the default's equivalent beam.

    Writes `electrical.json` (the block, open circuit) to `out_dir` and, with
    `update_provenance`, adds the `electrical` entry of `provenance.json`.
    **Returns:** that entry.
    """
    model = default_model() if model is None else model
    amplitude_m = PAPER["amplitude_m"] if amplitude_m is None else amplitude_m
    L = float(model.beam.L)
    b_p = float(model.beam.b)
    hs = np.geomspace(0.05e-3, 1e-3, 400)
    w = [_patch(h, L, b_p)["static_tip_deflection_m"] for h in hs]
    h_stiffest = float(hs[int(np.argmin(w))])

    def voltage(p):
        el = Electrical(Gamma=p["Gamma_C"], C_p=p["C_p_F"], x1=0.0, x2=min(p["length_m"], L))
        m = model.with_electrical(el)
        md = m.modal()
        theta = float(coupling_vector(el, model.beam.L, 1)[0])
        A = amplitude_m / float(md.z_tip[0])
        return {
            "V_oc_amplitude_V": abs(theta) * A / p["C_p_F"],
            "theta_C_per_m": theta,
            "open_circuit_stiffening": theta**2 / p["C_p_F"] / float(md.K[0, 0]),
        }

    nominal = _patch(PATCH_H_NOMINAL, L, b_p)
    nominal.update(voltage(nominal))
    band = []
    for h in (PATCH_H_BAND[0], PATCH_H_NOMINAL, PATCH_H_BAND[1]):
        p = _patch(h, L, b_p)
        p.update(voltage(p))
        band.append(p)
    V = [p["V_oc_amplitude_V"] for p in band]
    entry = {
        "PIC255": PIC255,
        "steel": STEEL,
        "patch_mass_kg": PATCH_MASS,
        "width_m": b_p,
        "x1_m": 0.0,
        "h_p_stiffest_m": h_stiffest,
        "static_tip_deflection_measured_m": 7.7e-3,
        "nominal": nominal,
        "thickness_band": band,
        "V_oc_amplitude_band_V": [min(V), max(V)],
        "recorded_amplitude_m": amplitude_m,
        "notes": "Patch thickness not published: 0.2 mm nominal (PI thin PIC255 plate; the "
        "stiffest 2.05-g patch under the Appendix A load, whose static deflection the "
        "steel-plus-patch laminate still overestimates), 0.1-0.3 mm band. The default "
        "params.json stays mechanical; electrical.json holds the patch in open circuit.",
    }
    log(
        f"PZT patch: h_p = {PATCH_H_NOMINAL * 1e3:.2f} mm, length "
        f"{nominal['length_m'] * 1e3:.1f} mm, h_pc = {nominal['h_pc_m'] * 1e3:.4f} mm, "
        f"Gamma = {nominal['Gamma_C']:.4e} C, C_p = {nominal['C_p_F'] * 1e9:.2f} nF; "
        f"open-circuit voltage for a = {amplitude_m * 1e3:.1f} mm: "
        f"{nominal['V_oc_amplitude_V']:.1f} V (band {min(V):.1f}-{max(V):.1f} V)"
    )
    if out_dir is None:
        out_dir = os.path.join(os.path.dirname(__file__), "data")
    block = {
        "Gamma": nominal["Gamma_C"],
        "C_p": nominal["C_p_F"],
        "x1": 0.0,
        "x2": min(nominal["length_m"], L),
        "R": None,
    }
    write_json(
        os.path.join(out_dir, "electrical.json"), {"electrical": block, "notes": entry["notes"]}
    )
    if update_provenance:
        path = os.path.join(out_dir, "provenance.json")
        with open(path) as fh:
            prov = json.load(fh)
        prov["electrical"] = entry
        write_json(path, prov)
    return entry
