"""A diagnosis of records of other channels than the tip's (voltage `V`, `w@x`, `a_vi`):
each record's fitted channels are views, one row of the signature each, made and simulated
by the calibration's one transform (`feh_jax._channel_fit`); this module adds the per-channel
adequacy of the final model, as calibrate's `adequacy["channels"]`."""

from __future__ import annotations

import numpy as np

from .._channel_fit import ChannelCampaign, per_channel
from .._verdict import judge
from .context import Context
from .lanes import Fit

__all__ = ["channel_adequacy"]


def channel_adequacy(ctx: Context, final: Fit) -> dict:
    """`{"channels": {c: {chi2, dof, p_value, status}}}` of the final model's views of each
    channel alone (`feh_jax._channel_fit.per_channel`, the one adequacy test with no
    parameter subtracted); `{}` for a tip-only campaign."""
    campaign = ctx.setup.campaign
    if not isinstance(campaign, ChannelCampaign):
        return {}
    w, (ts, mask, lset) = np.asarray(final.w), ctx.compare
    settings = ctx.setup.settings

    def judge_views(views, rows):
        return judge(views, w[rows], ts, mask, lset, settings.window, 0, settings.max_lines)

    return {"channels": per_channel(campaign, judge_views)}
