"""Figures like the paper's (matplotlib). Plotting stays out of the physics core.

The module never chooses a matplotlib backend: figures show inline in Jupyter, and each
function with a `path` writes the file there (creating its folder) and closes the figure.
"""

from __future__ import annotations

import os

import numpy as np

from ._bounded import BAD, run_status
from ._jsonio import atomic_path
from ._spectra import amplitude_spectrum, dominant_harmonic, steady_part

__all__ = [
    "fig4_record",
    "fig5_comparison",
    "fig7_power",
    "calibration_figures",
    "sweep_figure",
    "diagnosis_figures",
    "power_map_figure",
    "design_figure",
    "bifurcation_diagram",
]

# Legends outside the axes, to the right, so that they never cover a curve.
_OUTSIDE = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "fontsize": 8, "frameon": False}


def _subplots(path, *args, **kw):
    """`plt.subplots(*args, **kw)` where the figure is for the screen (`path` None: inline
    in Jupyter, or a window); a figure without pyplot where it only goes to a file.

    pyplot's import is about a third of a second, which a `feh-jax` command writing one
    figure need not pay, and a figure outside pyplot is not left open in its registry."""
    if path is None:
        import matplotlib.pyplot as plt

        return plt.subplots(*args, **kw)
    from matplotlib.figure import Figure

    grid = ("sharex", "sharey", "squeeze", "width_ratios", "height_ratios", "subplot_kw")
    sub = {k: kw.pop(k) for k in (*grid, "gridspec_kw") if k in kw}
    fig = Figure(**kw)  # the rest are the figure's, as in plt.subplots
    return fig, fig.subplots(*args, **sub)


def _save(fig, path, tight=True):
    """Write `fig` to `path` (its folder made), cropped to its content unless `tight` is
    False (a figure laid out to its size); atomically, so that an interrupted figure never
    stands as a truncated file. The format is `path`'s extension; without one, matplotlib's
    default, appended to the name (as `savefig` does)."""
    if path is not None:
        import matplotlib

        path = os.fspath(path)
        folder = os.path.dirname(path)
        if folder:
            os.makedirs(folder, exist_ok=True)
        fmt = os.path.splitext(path)[1][1:].lower()
        if not fmt:
            fmt = matplotlib.rcParams["savefig.format"]
            path = f"{path}.{fmt}"
        with atomic_path(path) as tmp:  # a .tmp name: the format must be given
            fig.savefig(tmp, format=fmt, dpi=120, bbox_inches="tight" if tight else None)
        if getattr(fig.canvas, "manager", None) is not None:  # a pyplot figure: release it
            import matplotlib.pyplot as plt

            plt.close(fig)
    return fig


def _envelope(t, w, bins=600):
    """Per-bin min and max of `w` (for drawing a long record as a band, not a black block)."""
    edges = np.linspace(t[0], t[-1], bins + 1)
    k = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, bins - 1)
    lo = np.full(bins, np.nan)
    hi = np.full(bins, np.nan)
    np.fmin.at(lo, k, w)
    np.fmax.at(hi, k, w)
    return 0.5 * (edges[:-1] + edges[1:]), lo, hi


def fig4_record(t, w, path=None, label="reconstructed record (not measured)", window_s=3.0):
    """Fig. 4: the tip displacement w(L, t) (m, shown in mm) against t (s).

    Top: the whole record as its envelope (per-bin min and max), with the zoomed window
    shaded. Bottom: `window_s` seconds from the middle of the record, the samples against
    the fitted sine (one harmonic, least squares on the whole record).
    """
    t = np.asarray(t, dtype=float)
    w = np.asarray(w, dtype=float) * 1e3
    fit = dominant_harmonic(t, w * 1e-3, n_harmonics=1)
    f0 = fit["frequency_Hz"]
    tc = t.mean()
    # The fit's phase is referred to the record's mean time.
    basis = lambda x: np.stack(  # noqa: E731
        [np.sin(2 * np.pi * f0 * (x - tc)), np.cos(2 * np.pi * f0 * (x - tc)), np.ones_like(x)], 1
    )
    c, *_ = np.linalg.lstsq(basis(t), w, rcond=None)
    a0 = min(max(tc - 0.5 * window_s, t[0]), t[-1] - window_s)
    a1 = a0 + window_s

    fig, (top, bot) = _subplots(
        path,
        2,
        1,
        figsize=(9, 5.2),
        gridspec_kw={"height_ratios": [1, 1.6]},
        constrained_layout=True,
    )
    # Bins of about two periods: the band shows how steady the amplitude is.
    tm, lo, hi = _envelope(t, w, bins=max(int((t[-1] - t[0]) * f0 / 2), 10))
    top.fill_between(tm, lo, hi, color="0.85", lw=0)
    top.plot(tm, hi, "k-", lw=0.8, label="envelope: max, min\nper 2 periods")
    top.plot(tm, lo, "k-", lw=0.8)
    top.axvspan(a0, a1, color="tab:orange", alpha=0.4, lw=0, label="window below")
    top.set_xlim(t[0], t[-1])
    top.set_xlabel("t (s)")
    top.set_ylabel("w(L, t) (mm)")
    top.set_title(
        f"Tip displacement; fitted sine a = {fit['amplitude_m'] * 1e3:.2f} mm, f = {f0:.3f} Hz",
        fontsize=10,
    )
    top.legend(**_OUTSIDE)
    sel = (t >= a0) & (t <= a1)
    tt = np.linspace(a0, a1, 1200)
    bot.plot(t[sel], w[sel], "k.", ms=3, label=label)
    bot.plot(tt, basis(tt) @ c, "r-", lw=1.0, label=f"fitted sine, {f0:.3f} Hz")
    bot.set_xlim(a0, a1)
    bot.set_xlabel("t (s)")
    bot.set_ylabel("w(L, t) (mm)")
    bot.legend(**_OUTSIDE)
    return _save(fig, path)


def fig5_comparison(
    t_rec,
    w_rec,
    t_mod,
    w_mod,
    path=None,
    discard=0.5,
    window_s=4.0,
    rec_label="record",
    mod_label="model",
    mod_status="ok",
):
    """Fig. 5: (a) time histories and (b) amplitude spectra, record against model.

    `mod_status` is the model run's status (`feh_jax._bounded`): a `failed` or `unbounded`
    run is not drawn (a note says so), one `past_small_deflection` is drawn dashed."""
    if mod_status in BAD:
        return _record_only(t_rec, w_rec, path, discard, window_s, rec_label, mod_label, mod_status)
    style = "r-" if mod_status == "ok" else "r--"
    if mod_status != "ok":
        mod_label += f" ({mod_status.replace('_', ' ')} limit)"
    fig, (a, b) = _subplots(path, 1, 2, figsize=(11, 3.8))
    tr, wr = steady_part(t_rec, w_rec, discard)
    tm, wm = steady_part(t_mod, w_mod, discard)
    hr, hm = dominant_harmonic(tr, wr), dominant_harmonic(tm, wm)
    # Align the model's phase to the record's for the time-history panel.
    lag = 0.0
    if hm["frequency_Hz"] > 0:
        dt = np.median(np.diff(tm))
        # Each steady part from its own start: the two runs need not cover the same times.
        grid = np.arange(0.0, window_s, dt)
        shifts = np.arange(0.0, 1.0 / hm["frequency_Hz"], dt)
        errs = [
            np.mean((np.interp(tr[0] + grid, tr, wr) - np.interp(tm[0] + grid + s, tm, wm)) ** 2)
            for s in shifts
        ]
        lag = shifts[int(np.argmin(errs))]
    sel = (tr >= tr[0]) & (tr <= tr[0] + window_s)
    a.plot(tr[sel] - tr[0], wr[sel] * 1e3, "k-", lw=0.8, label=rec_label)
    selm = (tm >= tm[0] + lag) & (tm <= tm[0] + lag + window_s)
    a.plot(tm[selm] - tm[0] - lag, wm[selm] * 1e3, style, lw=1.0, label=mod_label)
    a.set_xlabel("t (s, steady part)")
    a.set_ylabel("w(L, t) (mm)")
    a.set_title("(a) tip motion")
    a.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, frameon=False)
    fr, Ar = amplitude_spectrum(tr, wr)
    fm, Am = amplitude_spectrum(tm, wm)
    b.plot(fr, Ar * 1e3, "k-", lw=0.8, label=f"{rec_label}: {hr['frequency_Hz']:.3f} Hz")
    b.plot(fm, Am * 1e3, style, lw=1.0, label=f"{mod_label}: {hm['frequency_Hz']:.3f} Hz")
    b.set_xlim(0, max(12.0, 3.5 * hr["frequency_Hz"]))
    b.set_xlabel("f (Hz)")
    b.set_ylabel("amplitude (mm)")
    b.set_title("(b) spectrum of the tip motion")
    b.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2, frameon=False)
    fig.tight_layout()
    return _save(fig, path)


def _record_only(t_rec, w_rec, path, discard, window_s, rec_label, mod_label, status):
    """Fig. 5 without the model: its run failed or left the bounded regime (no curve)."""
    fig, (a, b) = _subplots(path, 1, 2, figsize=(11, 3.8))
    tr, wr = steady_part(t_rec, w_rec, discard)
    sel = tr <= tr[0] + window_s
    a.plot(tr[sel] - tr[0], wr[sel] * 1e3, "k-", lw=0.8, label=rec_label)
    fr, Ar = amplitude_spectrum(tr, wr)
    b.plot(fr, Ar * 1e3, "k-", lw=0.8, label=rec_label)
    note = {
        "unbounded": f"{mod_label}: unbounded (the tip passes the beam's length), not drawn",
        "failed": f"{mod_label}: the simulation failed, not drawn",
    }[status]
    for ax, title in ((a, "(a) tip motion"), (b, "(b) spectrum of the tip motion")):
        ax.text(0.5, 0.9, note, transform=ax.transAxes, ha="center", color="r", fontsize=8)
        ax.set_title(title)
        ax.set_ylabel("w(L, t) (mm)" if ax is a else "amplitude (mm)")
        ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16), frameon=False)
    a.set_xlabel("t (s, steady part)")
    b.set_xlabel("f (Hz)")
    fig.tight_layout()
    return _save(fig, path)


def fig7_power(traj, balance, path=None, periods=3):
    """Fig. 7: instantaneous power terms over a few periods, with the mean gamma-term."""
    t = np.asarray(traj.t)
    out = {k: np.asarray(v) for k, v in traj.out.items()}
    t0 = balance.get("t_start_s", t[len(t) // 2])
    if not np.isfinite(t0):
        t0 = t[len(t) // 2]
    f = (
        1.0
        / max((balance["t_end_s"] - balance["t_start_s"]) / max(balance["periods"] - 1, 1), 1e-9)
        if balance.get("periods", 0) > 1
        else 1.0
    )
    sel = (t >= t0) & (t <= t0 + periods / f)
    # The beta term exchanges tens of mW each period and averages to ~0; the terms the paper
    # compares are a few mW: each gets its own panel and scale.
    has_beta = "P_fluid_beam_position" in out
    fig, axs = _subplots(
        path,
        2 if has_beta else 1,
        1,
        figsize=(9, 5.4 if has_beta else 3.6),
        sharex=True,
        squeeze=False,
        constrained_layout=True,
    )
    ax = axs[0, 0]
    ax.plot(
        t[sel], out["P_f_to_VI"][sel] * 1e3, "b-", label=r"$P_{f\to VI} = F_t\,\dot w(L)$ (Eq. 15)"
    )
    ax.axhline(balance["P_f_to_VI_W"] * 1e3, color="b", ls="--", label=r"mean $P_{f\to VI}$")
    if "P_fluid_beam_velocity" in out:
        ax.plot(t[sel], out["P_fluid_beam_velocity"][sel] * 1e3, "r-", label=r"$\gamma$-term")
        ax.axhline(
            balance["P_fluid_beam_velocity_W"] * 1e3,
            color="r",
            ls="--",
            label=r"mean $\gamma$-term $=\overline{P}_{f\to b}$ (Eq. 19)",
        )
    ax.axhline(0.0, color="0.6", lw=0.6)
    ax.set_ylabel("power (mW)")
    ax.set_title(
        f"Power terms; balance (Eq. 18) relative error {balance['relative_error']:.2e}",
        fontsize=10,
    )
    ax.legend(**_OUTSIDE)
    if has_beta:
        bx = axs[1, 0]
        bx.plot(t[sel], out["P_fluid_beam_position"][sel] * 1e3, "g-", label=r"$\beta$-term")
        bx.axhline(0.0, color="0.6", lw=0.6)
        bx.set_ylabel("power (mW)")
        bx.legend(**_OUTSIDE)
    axs[-1, 0].set_xlabel("t (s)")
    return _save(fig, path)


def calibration_figures(campaign, result, table, out_dir, discard=0.5):
    """Fig. 5 for every record of a calibrated campaign (measured against the fitted model);
    a model run that failed or left the bounded regime (`feh_jax._bounded`) is not drawn."""
    from ._simulate import simulate
    from ._validity import deflection_limit

    model = result.model
    L, w_limit = float(model.beam.L), deflection_limit(model)
    paths = []
    for k, r in enumerate(campaign.records):
        if r.w is None:  # other channels only (a voltage): no tip record to draw
            continue
        w0 = r.harmonic()["amplitude_m"]
        tr = simulate(model, r.U, table, t1=45.0, fs=100.0, w0=w0, throw=False)
        status = run_status(tr.w, L, w_limit, solver_ok=int(tr.result) == 0)
        p = os.path.join(out_dir, f"fig5_record{k:02d}.png")
        fig5_comparison(
            r.t,
            r.w,
            np.asarray(tr.t),
            np.asarray(tr.w),
            p,
            discard=discard,
            rec_label=f"measured, U = {r.U:.3f} m/s",
            mod_label="calibrated model",
            mod_status=status,
        )
        paths.append(p)
    if len(result.history) > 1:
        fig, ax = _subplots(out_dir, figsize=(5, 3.2))
        ax.semilogy(result.history, "k.-")
        ax.set_xlabel("iteration")
        ax.set_ylabel("loss")
        ax.set_title("calibration")
        _save(fig, os.path.join(out_dir, "loss_history.png"))
    return paths


def sweep_figure(res, path=None):
    """Amplitude, frequency and mean power against U, with each lane's status."""
    U = np.asarray(res.U)
    # Margins fixed in inches, not found by tight_layout and a tight bounding box: those are
    # two layout passes over every text, 0.2 s of a 3 s warm `feh-jax sweep`. The right
    # margin holds the longest legend entry possible ("static_divergence (no value)").
    W, H, gap = 14.6, 3.6, 1.0
    fig, axs = _subplots(path, 1, 3, figsize=(W, H))
    fig.subplots_adjust(
        left=0.8 / W,
        right=1 - 2.2 / W,
        bottom=0.55 / H,
        top=1 - 0.4 / H,  # room for an offset label above the axis (1e-5+3e3, x10^6)
        wspace=gap / ((W - 0.8 - 2.2 - 2 * gap) / 3),
    )
    ok = np.array([s == "ok" for s in res.status])
    for ax, y, lab in zip(
        axs,
        (res.amplitude_m * 1e3, res.frequency_Hz, -res.P_f_to_VI_W * 1e3),
        ("amplitude (mm)", "frequency (Hz)", r"$-\overline{P}_{f\to VI}$ (mW)"),
        strict=True,
    ):
        ax.plot(U[ok], y[ok], "k.-", label="ok")
        for st, mk, col in (
            ("left_table", "o", "tab:blue"),
            ("decayed", "v", "tab:purple"),
            ("static_divergence", "x", "tab:orange"),
            ("solver_failure", "s", "tab:green"),
            ("unbounded", "^", "tab:red"),
        ):
            sel = np.array([s == st for s in res.status])
            fin = sel & np.isfinite(y)
            if fin.any():
                ax.plot(U[fin], y[fin], mk, color=col, mfc="none", label=st)
            if (sel & ~fin).any():
                # Lanes without a value: a rug along the bottom, not points at zero.
                ax.plot(
                    U[sel & ~fin],
                    np.full((sel & ~fin).sum(), 0.03),
                    mk,
                    color=col,
                    mfc="none",
                    transform=ax.get_xaxis_transform(),
                    label=f"{st} (no value)",
                )
        if res.divergence_velocity:
            ax.axvline(res.divergence_velocity, color="r", ls="--", label="divergence (linear)")
        if res.onset_velocity:
            ax.axvline(res.onset_velocity, color="b", ls="--", label="onset (linear)")
        ax.set_xlabel("U (m/s)")
        ax.set_ylabel(lab)
    by_label = {}
    for ax in axs:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            by_label.setdefault(lab, h)
    axs[-1].legend(by_label.values(), by_label.keys(), **_OUTSIDE)
    return _save(fig, path, tight=False)


def diagnosis_figures(diag, out_dir):
    """The figures of a [`Diagnosis`][]: `disagreement.png` (data, starting model and final
    model per feature against U), `spectra.png` (amplitude spectra per record, before and
    after) and `gap.png` (chi^2 per step)."""
    paths = []
    per = diag.disagreement["per_record"]
    U = np.array([p["U"] for p in per])
    fin = diag.gap_final
    panels = [
        ("frequency (Hz)", "frequency_data_Hz", "frequency_model_Hz", "frequency_error"),
        ("amplitude (mm; mV)", "amplitude_data_m", "amplitude_model_m", "amplitude_error"),
        ("offset (mm; mV)", "offset_data_m", "offset_model_m", None),
        ("2nd harmonic / 1st", "h2_data", "h2_model", None),
        ("3rd harmonic / 1st", "h3_data", "h3_model", None),
    ]
    fig, axs = _subplots(out_dir, 1, 5, figsize=(17, 3.4))
    for ax, (lab, kd, km, kf) in zip(axs, panels, strict=True):
        sc = 1e3 if "(mm" in lab else 1.0  # mm, and mV for a voltage channel's rows
        d, m0 = (np.array([p[k[:-1] + p.get("unit", "m") if k.endswith("_m") else k]
                           for p in per]) * sc for k in (kd, km))  # fmt: skip
        ax.plot(U, d, "ko", label="data")
        ax.plot(U, m0, "rx", ms=8, label="start model (calibrated)")
        if kf is not None:
            ax.plot(U, d * (1 + np.array(fin[kf])), "b+", ms=10, label="final model")
        ax.set_xlabel("U (m/s)")
        ax.set_title(lab, fontsize=9)
    axs[0].legend(fontsize=7)
    fig.suptitle(
        f"Where the model disagrees (largest: {diag.disagreement['largest']})", fontsize=10
    )
    paths.append(_save(fig, os.path.join(out_dir, "disagreement.png")))

    sp = diag.spectra
    if sp:
        n = len(sp["records"])
        fig, axs = _subplots(out_dir, n, 1, figsize=(8, 2.4 * n), squeeze=False)
        for i, ax in enumerate(axs[:, 0]):
            t, w = sp["records"][i]
            f, a = amplitude_spectrum(t, w)
            ax.semilogy(f, a * 1e3 + 1e-9, "k-", lw=0.8, label="data")
            for key, style, lab in (("initial", "r--", "start"), ("final", "b-", "final")):
                st = sp.get("status", {}).get(key, ["ok"] * n)[i]
                if st in BAD:  # no curve: a note in the legend says why
                    ax.plot([], [], style, lw=0.9, label=f"{lab} model: {st}, not drawn")
                    continue
                fm, am = amplitude_spectrum(sp["t"], sp[key][i])
                ax.semilogy(fm, am * 1e3 + 1e-9, style, lw=0.9, label=f"{lab} model")
            for ln in diag.lines[i]:
                ax.axvline(ln["frequency_Hz"], color="g", lw=0.6, ls=":")
            ax.set_ylim(1e-4, None)
            ax.set_ylabel("amplitude (mm)")
            ax.set_title(f"U = {sp['U'][i]:.3f} m/s", fontsize=9)
        axs[-1, 0].set_xlabel("frequency (Hz)")
        for i, ax in enumerate(axs[:, 0]):
            if i == 0 or any(s[i] in BAD for s in sp.get("status", {}).values()):
                ax.legend(fontsize=7)
        paths.append(_save(fig, os.path.join(out_dir, "spectra.png")))

    fig, ax = _subplots(out_dir, figsize=(5, 3.2))
    chis = [diag.gap_initial["chi2"]] + [s["loss_after"] for s in diag.steps]
    labels = ["start"] + [s["effect"] for s in diag.steps]
    ax.semilogy(range(len(chis)), chis, "ko-")
    ax.set_xticks(range(len(chis)), labels, rotation=20, fontsize=7)
    ax.set_ylabel("chi^2 (data scatter units)")
    ax.set_title("the gap after each named effect", fontsize=9)
    paths.append(_save(fig, os.path.join(out_dir, "gap.png")))
    return paths


def power_map_figure(pm, path=None):
    """P_el(U, R) as a map over speed and load, with the optimal load R_opt(U) on it."""
    fig, (ax, ax2) = _subplots(path, 1, 2, figsize=(11, 4))
    U, R = pm["U"], pm["R"]
    P = np.asarray(pm["P_el_W"], float) * 1e3
    if len(U) > 1:
        mesh = ax.pcolormesh(U, R, P.T, shading="nearest", cmap="viridis")
        fig.colorbar(mesh, ax=ax, label="mean P_el (mW)")
        ax.set_yscale("log")
        ax.set_xlabel("U (m/s)")
        ax.set_ylabel("R (ohm)")
        ok = [i for i, r in enumerate(pm["R_opt_ohm"]) if r is not None]
        ax.plot(U[ok], [pm["R_opt_ohm"][i] for i in ok], "w.-", label="R_opt(U)")
        ax.legend(loc="upper right")
        ax.set_title("Mean power into the load (blank: not ok)")
    else:
        ax.semilogx(R, P[0], "k.-")
        ax.set_xlabel("R (ohm)")
        ax.set_ylabel("mean P_el (mW)")
        ax.set_title(f"U = {U[0]:.3f} m/s")
    for i in range(len(U)):
        ax2.semilogx(R, P[i], ".-", label=f"U = {U[i]:.3f} m/s")
    ax2.set_xlabel("R (ohm)")
    ax2.set_ylabel("mean P_el (mW)")
    ax2.set_title("Power against load at each speed")
    if len(U) <= 8:
        ax2.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def design_figure(result, path=None):
    """The optimiser's history and the local grid check around the optimum."""
    free = list(result.parameters)
    fig, axes = _subplots(path, 1, 1 + len(free), figsize=(4.2 * (1 + len(free)), 3.6))
    axes = np.atleast_1d(axes)
    P = [np.mean(h["P_el_W"]) * 1e3 for h in result.history]
    axes[0].plot(P, "k.-")
    axes[0].axhline(result.baseline_W * 1e3, color="gray", ls="--", label="start")
    axes[0].set_xlabel("step")
    axes[0].set_ylabel("mean P_el (mW)")
    axes[0].set_title(f"gain x{result.gain:.3f}")
    axes[0].legend()
    for ax, p in zip(axes[1:], free, strict=True):
        g = result.grid_check[p]
        ax.plot(g["values"], np.asarray(g["P_el_W"]) * 1e3, "k.-")
        ax.axvline(result.parameters[p], color="r", label="optimum")
        ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 3))
        ax.set_xlabel(p + (" (grid uniform in log)" if g["coordinate"] == "log" else ""))
        ax.set_ylabel("mean P_el (mW)")
        verdict = "confirmed" if g["confirmed"] else "NOT confirmed"
        ax.set_title(f"grid check: {verdict} (best/opt = {1 / g['best_grid_gain']:.4f})")
        ax.legend()
    fig.tight_layout()
    return _save(fig, path)


_BIF_MARKERS = {
    "hopf": ("o", "tab:blue"),
    "fold": ("s", "tab:red"),
    "period_doubling": ("^", "tab:green"),
    "torus": ("D", "tab:purple"),
    "divergence": ("x", "k"),
}


def bifurcation_diagram(branch, path=None, ax=None, xlabel=None):
    """Tip amplitude (mm) against the parameter of a [`Branch`][]: stable cycles solid,
    unstable dashed, the rest position at zero amplitude, markers at the bifurcations, hollow
    grey circles at the points whose stability is not reliable (`Branch.reliable`)."""
    fig = None
    if ax is None:
        fig, ax = _subplots(path, figsize=(6.4, 4.2))
    p, a, st = np.asarray(branch.p), np.asarray(branch.amplitude) * 1e3, np.asarray(branch.stable)
    start = 0
    for i in range(1, len(p) + 1):
        if i == len(p) or st[i] != st[start]:
            j = min(i + 1, len(p))  # overlap one point so the segments join
            ax.plot(
                p[start:j], a[start:j], "k-" if st[start] else "k--", lw=1.6 if st[start] else 1.2
            )
            start = i
    ax.plot([], [], "k-", label="stable cycle")
    ax.plot([], [], "k--", label="unstable cycle")
    bad = ~np.asarray(getattr(branch, "reliable", np.ones(len(p), bool)), bool)
    if bad.any():  # stability not told there: hollow grey markers over the line
        ax.plot(
            p[bad],
            a[bad],
            "o",
            color="0.55",
            mfc="white",
            ms=4,
            mew=1.0,
            zorder=3,
            label="stability not reliable",
        )
    seen = set()
    for b in branch.bifurcations:
        mk, col = _BIF_MARKERS[b["type"]]
        ok = b.get("reliable", True)
        name = b["type"].replace("_", " ") + ("" if ok else " (not reliable)")
        ax.plot(
            b["p"],
            b["amplitude"] * 1e3,
            mk,
            color=col if ok else "0.55",
            mfc="none" if mk not in "x" else (col if ok else "0.55"),
            ms=8,
            mew=1.8,
            label=name if name not in seen else None,
        )
        seen.add(name)
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.set_xlabel(xlabel or ("U (m/s)" if branch.param == "U" else branch.param))
    ax.set_ylabel("tip amplitude, half peak to peak (mm)")
    ax.legend(fontsize=8)
    if fig is None:
        return ax
    fig.tight_layout()
    return _save(fig, path)


def discovery_figure(diag, path=None):
    """The discovery stage of a [`Diagnosis`][] (`diagnose(..., discover=True)`): the
    learned tip force against the chosen closed form along the fitted trajectory of each
    record (N against t, s), and the gap (chi^2) of the library's model, the learned force
    and the final model with the discovered terms. `path` None: for the screen."""
    smp, disc = diag.discovery_samples, diag.discovery
    if not smp:
        return None
    fig, axs = _subplots(path, 1, 2, figsize=(12, 3.6), width_ratios=(3, 1))
    rec = np.asarray(smp["rec"])
    for r in np.unique(rec)[:3]:
        on = rec == r
        t = np.asarray(smp["t"])[on]
        line = axs[0].plot(t, 1e3 * np.asarray(smp["learned"])[on], lw=1,
                           label=f"learned, U = {float(np.asarray(smp['U'])[on][0]):.3g} m/s")  # fmt: skip
        axs[0].plot(t, 1e3 * np.asarray(smp["closed"])[on], "--", lw=1, color=line[0].get_color())
    axs[0].set_xlabel("t (s)")
    axs[0].set_ylabel("tip force (mN)")
    axs[0].set_title(f"learned force (solid) and closed form (dashed), R^2 = {smp['r2']:.3f}",
                     fontsize=9)  # fmt: skip
    axs[0].legend(fontsize=7)
    lib = disc.get("library_adequacy", {}).get("chi2", np.nan)
    bars = {"library": lib, "learned": disc.get("learned", {}).get("chi2", np.nan)}
    if diag.discovered:
        bars["discovered"] = diag.adequacy.get("chi2", np.nan)
    axs[1].bar(
        list(bars), list(bars.values()), color=["tab:red", "tab:gray", "tab:blue"][: len(bars)]
    )
    axs[1].axhline(float(diag.adequacy.get("dof", 0) or 0), color="k", lw=0.8, ls=":")
    axs[1].set_yscale("log")
    axs[1].set_title("chi^2 (dotted: dof)", fontsize=9)
    return _save(fig, path) if path is not None else fig
