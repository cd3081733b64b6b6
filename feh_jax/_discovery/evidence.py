"""How much the learned force of the discovery stage learned, in the units that say whether
it is noise: its size along the fitted trajectories against the force scale $F_s$ and
against the force that moves the features by one scatter, and its chi^2 drop."""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._diagnosis.lanes import predict

__all__ = ["learned_size"]


def learned_size(res, theta, active, lf, samples, full) -> dict:
    """The size of the trained force `lf` (a `LearnedForce`, network and lines) in the
    residuals `res` (their model `full` with `lf`) at the trained `theta`: `force_rms_N`
    its RMS along the fitted trajectories (`samples["learned"]`, N), `force_rms_over_F_s`
    against $F_s$, `features_moved_sigma` $\\|r(F_\\theta) - r(0)\\|$ the whitened features'
    change that the force makes (in scatters, summed in quadrature), and `force_1sigma_N`
    the RMS force of the same shape that moves them by one scatter (linear response)."""
    last = lf.mlp.layers[-1]
    zero = (jnp.zeros_like(lf.amp), jnp.zeros_like(last.weight), jnp.zeros_like(last.bias))
    lf0 = eqx.tree_at(lambda m: (m.amp, m.mlp.layers[-1].weight, m.mlp.layers[-1].bias), lf, zero)
    r1 = np.asarray(predict(res, theta, active)).ravel()
    res0 = dataclasses.replace(res, model=full.with_effect(lf0))
    r0 = np.asarray(predict(res0, theta, active)).ravel()
    ok = np.isfinite(r1) & np.isfinite(r0)
    moved = float(np.sqrt(np.sum((r1[ok] - r0[ok]) ** 2)))
    rms = float(np.sqrt(np.mean(np.asarray(samples["learned"]) ** 2)))
    F_s = float(lf.F_s)
    return {
        "force_rms_N": rms,
        "F_s_N": F_s,
        "force_rms_over_F_s": rms / F_s,
        "features_moved_sigma": moved,
        "force_1sigma_N": rms / moved if moved > 0 else None,
    }
