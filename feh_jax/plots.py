"""Figures like the paper's (matplotlib, off-screen). Plotting stays out of the physics core."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ._spectra import amplitude_spectrum, dominant_harmonic, steady_part  # noqa: E402

__all__ = [
    "fig4_record",
    "fig5_comparison",
    "fig7_power",
    "calibration_figures",
    "sweep_figure",
    "diagnosis_figures",
    "bifurcation_diagram",
]


def _save(fig, path):
    if path is not None:
        fig.savefig(path, dpi=120, bbox_inches="tight")
        plt.close(fig)
    return fig


def fig4_record(t, w, path=None, label="reconstructed record (not measured)"):
    """Fig. 4: tip displacement over the whole record, with an inset of the fitted sine."""
    fit = dominant_harmonic(t, w, n_harmonics=1)
    fig, ax = plt.subplots(figsize=(9, 3.6))
    ax.plot(t, np.asarray(w) * 1e3, "k-", lw=0.5, label=label)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("w(L, t) (mm)")
    ax.set_title(
        f"Tip displacement; fitted sine a = {fit['amplitude_m'] * 1e3:.2f} mm, "
        f"f = {fit['frequency_Hz']:.3f} Hz"
    )
    ax.legend(loc="lower right", fontsize=8)
    ins = ax.inset_axes([0.6, 0.62, 0.38, 0.34])
    sel = (np.asarray(t) >= 5) & (np.asarray(t) <= 9)
    ts = np.asarray(t)[sel]
    ins.plot(ts, np.asarray(w)[sel] * 1e3, "k.", ms=2)
    tt = np.linspace(5, 9, 800)
    tc = np.asarray(t).mean()
    # The fit's phase is referred to the record's mean time.
    X = np.stack(
        [
            np.sin(2 * np.pi * fit["frequency_Hz"] * (ts - tc)),
            np.cos(2 * np.pi * fit["frequency_Hz"] * (ts - tc)),
            np.ones_like(ts),
        ],
        1,
    )
    c, *_ = np.linalg.lstsq(X, np.asarray(w)[sel], rcond=None)
    fitted = (
        c[0] * np.sin(2 * np.pi * fit["frequency_Hz"] * (tt - tc))
        + c[1] * np.cos(2 * np.pi * fit["frequency_Hz"] * (tt - tc))
        + c[2]
    )
    ins.plot(tt, fitted * 1e3, "r-", lw=0.8)
    ins.set_xlim(5, 9)
    ins.tick_params(labelsize=7)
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
):
    """Fig. 5: (a) time histories and (b) amplitude spectra, record against model."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.8))
    tr, wr = steady_part(t_rec, w_rec, discard)
    tm, wm = steady_part(t_mod, w_mod, discard)
    hr, hm = dominant_harmonic(tr, wr), dominant_harmonic(tm, wm)
    # Align the model's phase to the record's for the time-history panel.
    lag = 0.0
    if hm["frequency_Hz"] > 0:
        dt = np.median(np.diff(tm))
        grid = tr[0] + np.arange(0.0, window_s, dt)
        shifts = np.arange(0.0, 1.0 / hm["frequency_Hz"], dt)
        errs = [
            np.mean((np.interp(grid, tr, wr) - np.interp(grid + s, tm, wm)) ** 2) for s in shifts
        ]
        lag = shifts[int(np.argmin(errs))]
    sel = (tr >= tr[0]) & (tr <= tr[0] + window_s)
    a.plot(tr[sel] - tr[0], wr[sel] * 1e3, "k-", lw=0.8, label=rec_label)
    selm = (tm >= tr[0] + lag) & (tm <= tr[0] + lag + window_s)
    a.plot(tm[selm] - tr[0] - lag, wm[selm] * 1e3, "r-", lw=1.0, label=mod_label)
    a.set_xlabel("t (s, steady part)")
    a.set_ylabel("w(L, t) (mm)")
    a.set_title("(a) tip motion")
    a.legend(fontsize=8)
    fr, Ar = amplitude_spectrum(tr, wr)
    fm, Am = amplitude_spectrum(tm, wm)
    b.plot(fr, Ar * 1e3, "k-", lw=0.8, label=f"{rec_label}: {hr['frequency_Hz']:.3f} Hz")
    b.plot(fm, Am * 1e3, "r-", lw=1.0, label=f"{mod_label}: {hm['frequency_Hz']:.3f} Hz")
    b.set_xlim(0, max(12.0, 3.5 * hr["frequency_Hz"]))
    b.set_xlabel("f (Hz)")
    b.set_ylabel("amplitude (mm)")
    b.set_title("(b) spectrum of the tip motion")
    b.legend(fontsize=8)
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
    fig, ax = plt.subplots(figsize=(9, 3.8))
    ax.plot(
        t[sel], out["P_f_to_VI"][sel] * 1e3, "b-", label=r"$P_{f\to VI} = F_t\,\dot w(L)$ (Eq. 15)"
    )
    if "P_fluid_beam_velocity" in out:
        ax.plot(t[sel], out["P_fluid_beam_velocity"][sel] * 1e3, "r-", label=r"$\gamma$-term")
        ax.axhline(
            balance["P_fluid_beam_velocity_W"] * 1e3,
            color="r",
            ls="--",
            label=r"mean $\gamma$-term $=\overline{P}_{f\to b}$ (Eq. 19)",
        )
    if "P_fluid_beam_position" in out:
        ax.plot(t[sel], out["P_fluid_beam_position"][sel] * 1e3, "g-", label=r"$\beta$-term")
    ax.axhline(balance["P_f_to_VI_W"] * 1e3, color="b", ls="--", label=r"mean $P_{f\to VI}$")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("power (mW)")
    ax.set_title(f"Power terms; balance (Eq. 18) relative error {balance['relative_error']:.2e}")
    ax.legend(fontsize=7, loc="upper right", ncol=2)
    return _save(fig, path)


def calibration_figures(campaign, result, table, out_dir, discard=0.5):
    """Fig. 5 for every record of a calibrated campaign (measured against the fitted model)."""
    import os

    from ._simulate import simulate

    model = result.model
    paths = []
    for k, r in enumerate(campaign.records):
        tr = simulate(model, table, r.U, t1=45.0, fs=100.0, w0=r.harmonic()["amplitude_m"])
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
        )
        paths.append(p)
    if len(result.history) > 1:
        fig, ax = plt.subplots(figsize=(5, 3.2))
        ax.semilogy(result.history, "k.-")
        ax.set_xlabel("iteration")
        ax.set_ylabel("loss")
        ax.set_title("calibration")
        _save(fig, os.path.join(out_dir, "loss_history.png"))
    return paths


def sweep_figure(res, path=None):
    """Amplitude, frequency and mean power against U, with each lane's status."""
    U = np.asarray(res.U)
    fig, axs = plt.subplots(1, 3, figsize=(13, 3.6))
    ok = np.array([s == "ok" for s in res.status])
    for ax, y, lab in zip(
        axs,
        (res.amplitude_m * 1e3, res.frequency_Hz, -res.P_f_to_VI_W * 1e3),
        ("amplitude (mm)", "frequency (Hz)", r"$-\overline{P}_{f\to VI}$ (mW)"),
        strict=True,
    ):
        ax.plot(U[ok], y[ok], "k.-", label="ok")
        for st, mk in (
            ("left_table", "o"),
            ("decayed", "v"),
            ("static_divergence", "x"),
            ("solver_failure", "s"),
        ):
            sel = np.array([s == st for s in res.status])
            if sel.any():
                ax.plot(
                    U[sel], np.where(np.isfinite(y[sel]), y[sel], 0.0), mk, mfc="none", label=st
                )
        if res.divergence_velocity:
            ax.axvline(res.divergence_velocity, color="r", ls="--", label="divergence (linear)")
        if res.onset_velocity:
            ax.axvline(res.onset_velocity, color="b", ls="--", label="onset (linear)")
        ax.set_xlabel("U (m/s)")
        ax.set_ylabel(lab)
    axs[0].legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, path)


def diagnosis_figures(diag, out_dir):
    """The figures of a [`Diagnosis`][]: `disagreement.png` (data, starting model and final
    model per feature against U), `spectra.png` (amplitude spectra per record, before and
    after) and `gap.png` (chi^2 per step)."""
    import os

    paths = []
    per = diag.disagreement["per_record"]
    U = np.array([p["U"] for p in per])
    fin = diag.gap_final
    panels = [
        ("frequency (Hz)", "frequency_data_Hz", "frequency_model_Hz", "frequency_error"),
        ("amplitude (mm)", "amplitude_data_m", "amplitude_model_m", "amplitude_error"),
        ("offset (mm)", "offset_data_m", "offset_model_m", None),
        ("2nd harmonic / 1st", "h2_data", "h2_model", None),
        ("3rd harmonic / 1st", "h3_data", "h3_model", None),
    ]
    fig, axs = plt.subplots(1, 5, figsize=(17, 3.4))
    for ax, (lab, kd, km, kf) in zip(axs, panels, strict=True):
        sc = 1e3 if "(mm)" in lab else 1.0
        d = np.array([p[kd] for p in per]) * sc
        m0 = np.array([p[km] for p in per]) * sc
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
        fig, axs = plt.subplots(n, 1, figsize=(8, 2.4 * n), squeeze=False)
        for i, ax in enumerate(axs[:, 0]):
            t, w = sp["records"][i]
            f, a = amplitude_spectrum(t, w)
            ax.semilogy(f, a * 1e3 + 1e-9, "k-", lw=0.8, label="data")
            for key, style, lab in (("initial", "r--", "start"), ("final", "b-", "final")):
                fm, am = amplitude_spectrum(sp["t"], sp[key][i])
                ax.semilogy(fm, am * 1e3 + 1e-9, style, lw=0.9, label=f"{lab} model")
            for ln in diag.lines[i]:
                ax.axvline(ln["frequency_Hz"], color="g", lw=0.6, ls=":")
            ax.set_ylim(1e-4, None)
            ax.set_ylabel("amplitude (mm)")
            ax.set_title(f"U = {sp['U'][i]:.3f} m/s", fontsize=9)
        axs[-1, 0].set_xlabel("frequency (Hz)")
        axs[0, 0].legend(fontsize=7)
        paths.append(_save(fig, os.path.join(out_dir, "spectra.png")))

    fig, ax = plt.subplots(figsize=(5, 3.2))
    chis = [diag.gap_initial["chi2"]] + [s["loss_after"] for s in diag.steps]
    labels = ["start"] + [s["effect"] for s in diag.steps]
    ax.semilogy(range(len(chis)), chis, "ko-")
    ax.set_xticks(range(len(chis)), labels, rotation=20, fontsize=7)
    ax.set_ylabel("chi^2 (data scatter units)")
    ax.set_title("the gap after each named effect", fontsize=9)
    paths.append(_save(fig, os.path.join(out_dir, "gap.png")))
    return paths


_BIF_MARKERS = {
    "hopf": ("o", "tab:blue"),
    "fold": ("s", "tab:red"),
    "period_doubling": ("^", "tab:green"),
    "torus": ("D", "tab:purple"),
    "divergence": ("x", "k"),
}


def bifurcation_diagram(branch, path=None, ax=None, xlabel=None):
    """Tip amplitude (mm) against the parameter of a [`Branch`][]: stable cycles solid,
    unstable dashed, the rest position at zero amplitude, markers at the bifurcations."""
    fig = None
    if ax is None:
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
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
    seen = set()
    for b in branch.bifurcations:
        mk, col = _BIF_MARKERS[b["type"]]
        ax.plot(
            b["p"],
            b["amplitude"] * 1e3,
            mk,
            color=col,
            mfc="none" if mk not in "x" else col,
            ms=8,
            mew=1.8,
            label=b["type"].replace("_", " ") if b["type"] not in seen else None,
        )
        seen.add(b["type"])
    ax.axhline(0.0, color="0.6", lw=0.8)
    ax.set_xlabel(xlabel or ("U (m/s)" if branch.param == "U" else branch.param))
    ax.set_ylabel("tip amplitude, half peak to peak (mm)")
    ax.legend(fontsize=8)
    if fig is None:
        return ax
    fig.tight_layout()
    return _save(fig, path)
