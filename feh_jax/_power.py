"""Power transfers of Sec. 3.2 (Eqs. 15-20), averaged over a whole number of periods.

- $P_{f\\to VI} = F_t\\,\\dot w(L,t)$ (Eq. 15), the fluid's power on the VI;
- $P_{f\\to b} = \\zeta(2\\gamma\\omega_{10}\\dot A^2 + \\beta\\rho_fU^2/(\\rho S)A\\dot A)$, the
  integrand of Eq. 19 (with $N$ modes, summed over modes);
- the balance of Eqs. 18/20, $\\overline P_{f\\to b} = -\\overline P_{f\\to VI}$, reported with its
  relative error $|\\overline P_{f\\to b} + \\overline P_{f\\to VI}|/|\\overline P_{f\\to b}|$.

Within the model the mechanical energy is conserved over a cycle, so the balance closes up
to the power of the remaining effects (the axial tip force, chiefly); `closure_residual`
reports what is left once every term is counted, a check of the integration itself.

With a piezoelectric patch, `P_electromechanical` (the coupling's power on the beam) is one
of those terms, and the electrical side closes separately: over whole periods
$-\\overline{P}_{electromechanical} = \\overline{V^2/R}$, the stored $\\tfrac12C_pV^2$ being
periodic. Hence the fluid input equals the mechanical dissipation plus $\\overline{V^2/R}$.
"""

from __future__ import annotations

import numpy as np

from ._spectra import steady_part, whole_periods

__all__ = ["power_balance"]

_FLUID_BEAM = ("P_fluid_beam_velocity", "P_fluid_beam_position")


def power_balance(traj, discard: float = 0.5) -> dict:
    """Mean powers over whole periods of the steady part of a [`Trajectory`][].

    **Returns:** a dict with `P_f_to_b_W`, `P_f_to_VI_W`, `relative_error`, `P_<effect>_W`
    for each effect, `closure_residual` (dimensionless, all terms summed over the largest
    one), `periods` and the window `t_start_s`, `t_end_s`. NaN entries when the record does
    not oscillate. With a patch also `P_el_W` (mean $V^2/R$) and `electrical_balance_error`
    $|\\overline P_{electromechanical} + \\overline P_{el}|/\\overline P_{el}$ (NaN in open
    circuit); `P_el` is not counted again in `closure_residual`.
    """
    t = np.asarray(traj.t)
    out = {k: np.asarray(v) for k, v in traj.out.items()}
    _, w = steady_part(t, out["w"], discard)
    offset = len(t) - len(w)
    span = whole_periods(t[offset:], w)
    keys = [k for k in out if k.startswith("P_")]
    mech = [k for k in keys if k != "P_el"]
    if span is None:
        res = {f"{k}_W": float("nan") for k in keys}
        res.update(
            P_f_to_b_W=float("nan"),
            relative_error=float("nan"),
            periods=0,
            closure_residual=float("nan"),
            t_start_s=float("nan"),
            t_end_s=float("nan"),
        )
        return res
    i0, i1 = span[0] + offset, span[1] + offset
    x = out["w"][i0:i1] - out["w"][i0:i1].mean()
    periods = int(np.sum((x[:-1] < 0) & (x[1:] >= 0))) + 1
    mean = {k: float(np.mean(out[k][i0:i1])) for k in keys}
    P_fb = sum(mean.get(k, 0.0) for k in _FLUID_BEAM)
    P_vi = mean["P_f_to_VI"]
    res = {f"{k}_W": v for k, v in mean.items()}
    total = sum(mean[k] for k in mech)
    scale = max(abs(mean[k]) for k in mech)
    if "P_el" in mean:
        P_el = mean["P_el"]
        res["electrical_balance_error"] = (
            abs(mean["P_electromechanical"] + P_el) / P_el if P_el > 0 else float("nan")
        )
    res.update(
        P_f_to_b_W=P_fb,
        relative_error=abs(P_fb + P_vi) / abs(P_fb) if P_fb != 0 else float("nan"),
        closure_residual=abs(total) / scale if scale > 0 else float("nan"),
        periods=periods,
        t_start_s=float(t[i0]),
        t_end_s=float(t[i1]),
    )
    return res
