"""The `feh-jax` command line (click): it parses, calls the library and writes its results
as machine-readable JSON or CSV. The console script enters through `_feh_jax_cli`, which
sets the process's environment first."""

from __future__ import annotations

import json
import os

import click
import numpy as np

from ._cli_outputs import Group, not_fitted, out_dir_option, outputs
from ._cli_specs import continuation_range, speeds
from ._progress import stage


def _log(msg):
    click.echo(msg, err=True)


def _fail(e):
    raise click.ClickException(str(e))


def _load(params, table):
    from ._defaults import default_model, default_table
    from ._force_table import ForceTable
    from ._params import load_params

    model = load_params(params) if params else default_model()
    tb = ForceTable.from_csv(table) if table else default_table()
    return model, tb


def _split(spec):
    """A comma list as a list of its non-empty items; None stays None."""
    return None if spec is None else [f.strip() for f in spec.split(",") if f.strip()]


def _save(path, result, msgs):
    """Write a result's JSON once, its validity warnings inside."""
    from ._jsonio import write_json

    write_json(path, result.to_dict() | {"warnings": msgs})


def _warnings(issues, strict, wrote=None, printed=()):
    """Print validity warnings to stderr (those not `printed` already); with --strict, fail
    after the outputs are written."""
    msgs = list(dict.fromkeys(str(i) for i in issues))
    for m in msgs:
        if m not in printed:
            _log(f"warning: {m}")
    if strict and msgs:
        where = f" (outputs written to {wrote} for inspection)" if wrote else ""
        _fail(f"--strict: {len(msgs)} validity warning(s){where}; the first: {msgs[0]}")
    return msgs


_STRICT = click.option(
    "--strict", is_flag=True, help="Treat any validity warning as an error (exit status 1)."
)
_NO_FIGURES = click.option("--no-figures", is_flag=True, help="Skip the figures.")
_OUT_DIR = out_dir_option  # --out DIR and --overwrite
_TABLE = click.option(
    "--table",
    type=click.Path(exists=True, dir_okay=False),
    help="Force table CSV (default: embedded).",
)
_RESAMPLE = click.option(
    "--resample", is_flag=True, help="Resample unevenly sampled records onto a uniform grid."
)
_MAX_GAP = click.option(
    "--max-gap",
    default=3,
    show_default=True,
    help="Longest gap (missing samples) that --resample may bridge by interpolation.",
)


def _params(help="params.json (default: embedded)."):
    return click.option("--params", type=click.Path(exists=True, dir_okay=False), help=help)


@click.group(cls=Group)
@click.version_option(package_name="feh_jax")
def main():
    """feh_jax: cantilever flow energy harvesters with C-shaped vibration inducers.

    Compiled programs are kept in ~/.cache/feh_jax (JAX's persistent cache), and the main
    ones also stored traced (jax.export), so a second call skips tracing and compilation;
    FEH_JAX_NO_CACHE=1 turns both off, FEH_JAX_STORE_PROGRAMS=0 the stored programs only,
    FEH_JAX_CACHE_DIR moves the folder.
    """
    # Files only, no window: the CLI picks the backend for itself (the library never does).
    os.environ.setdefault("MPLBACKEND", "Agg")
    from ._compile import enable_compilation_cache, env_flag

    # Stored programs on by default here, opt-in in the library: a CLI call is one short
    # process, where tracing is most of a warm call (benchmarks/README.md).
    enable_compilation_cache(store_programs=env_flag("FEH_JAX_STORE_PROGRAMS", True))


@main.command()
@_OUT_DIR
@click.option("--t1", default=45.0, show_default=True, help="Simulated time (s).")
@_NO_FIGURES
@_STRICT
def reproduce(out, overwrite, t1, no_figures, strict):
    """Run the paper's model on the embedded default data; write reproduce.json and figures."""
    from ._reproduce import format_table
    from ._reproduce import reproduce as run

    folder = outputs(out, overwrite)
    folder.begin()  # before the work: the library writes as it goes
    res = run(out, t1=t1, figures=not no_figures, log=_log)
    folder.finish()
    click.echo(format_table(res))
    _log(f"wrote {os.path.join(out, 'reproduce.json')} ({res['wall_time_s']:.1f} s)")
    _warnings(res["warnings"], strict, out)


@main.command()
@_OUT_DIR
def defaults(out, overwrite):
    """Write the default params.json and force_table.csv."""
    from ._defaults import default_model, default_table
    from ._params import save_params

    folder = outputs(out, overwrite)
    folder.begin()
    save_params(default_model(), os.path.join(out, "params.json"))
    default_table().to_csv(os.path.join(out, "force_table.csv"))
    folder.finish()
    _log(f"wrote {out}/params.json and {out}/force_table.csv")


@main.command()
@_params()
@_TABLE
@click.option("--U", "U", type=float, default=0.63, show_default=True, help="Flow speed (m/s).")
@click.option("--t1", type=float, default=45.0, show_default=True, help="End time (s).")
@click.option(
    "--w0", type=float, default=1e-3, show_default=True, help="Initial tip displacement (m)."
)
@click.option(
    "--v0", type=float, default=0.0, show_default=True, help="Initial tip velocity (m/s)."
)
@click.option(
    "--fs", type=float, default=100.0, show_default=True, help="Output sampling rate (Hz)."
)
@click.option(
    "--fixed-step", type=float, default=None, help="Use a fixed step (s) instead of adaptive."
)
@click.option(
    "--channel", "channels", multiple=True, help="Also write a measured channel: w@<x in m>, a_vi."
)
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False), help="Output CSV.")
@_STRICT
def simulate(params, table, U, t1, w0, v0, fs, fixed_step, channels, out, strict):
    """Simulate one run; write t,w (s, m) and the other sampled outputs as CSV."""
    from ._channels import channel_signal, check_channels
    from ._jsonio import write_csv
    from ._simulate import simulate as sim
    from ._validity import check_run

    try:
        if not U > 0:
            raise ValueError(f"--U must be > 0, got {U}")
        model, tb = _load(params, table)
        check_channels(model, channels, "--channel")
        folder = outputs(out, file=True, params=params, table=table)
        adaptive = fixed_step is None
        dt = 2e-3 if fixed_step is None else fixed_step  # 0 is refused, not replaced
        stage("simulate", f"compiling and integrating {t1:g} s at U = {U:g} m/s")
        # A failure raises the library's message (static divergence named where it is).
        traj = sim(model, U, tb, t1=t1, fs=fs, w0=w0, v0=v0, adaptive=adaptive, dt=dt, check=False)
    except (ValueError, RuntimeError) as e:
        _fail(e)
    cols = ["w", "dw", "rotation", "alpha_r", "U_r", "F_l", "F_t", "P_f_to_VI"]
    if model.electrical is not None:
        cols += ["V", "P_el"]  # V (V), power into the load (W)
    more = [c for c in dict.fromkeys(channels) if c not in cols]  # w@x (m), a_vi (m/s^2)
    series = [traj.out[c] for c in cols] + [channel_signal(model, tb, traj, c) for c in more]
    cols += more
    folder.begin()
    data = np.stack([np.asarray(traj.t)] + [np.asarray(v) for v in series], 1)
    write_csv(out, ["t"] + cols, ([f"{v:.10g}" for v in row] for row in data))
    folder.finish()
    summary = {
        "samples": int(len(traj.t)),
        "fraction_outside_table": float(traj.fraction_outside_table),
        "max_abs_alpha_r_deg": float(np.rad2deg(traj.max_abs_alpha_r)),
        "warnings": [str(i) for i in check_run(model, traj, tb)],
    }
    _warnings(summary["warnings"], strict, out)
    click.echo(json.dumps(summary))


def _campaign(path, model, table, resample, max_gap):
    """Load a campaign, checked against the beam's length; log what resampling filled and,
    before any fit starts, the records' amplitudes that no small-deflection model reaches.

    **Returns:** `(campaign, early)`, `early` the warnings already printed."""
    from ._data import load_campaign
    from ._validity import check_campaign

    camp = load_campaign(path, resample=resample, max_gap=max_gap, L=float(model.beam.L))
    for r in camp.records:
        if r.filled_fraction > 0:
            _log(f"{r.name}: {r.filled_fraction:.2%} of the samples filled by interpolation")
    early = [str(i) for i in check_campaign(model, camp, table, frequency=False)]
    for m in early:
        _log(f"warning: {m}")
    return camp, early


_CALIBRATION_SUMMARY = (
    "parameters",
    "uncertainty",
    "converged",
    "message",
    "adequacy",
    "loss_initial",
    "loss_final",
    "wall_time_s",
    "warnings",
)


@main.command()
@click.argument("campaign", type=click.Path(exists=True, dir_okay=False))
@_params("Starting params.json.")
@_TABLE
@click.option(
    "--free",
    default="gamma,beta",
    show_default=True,
    help="Comma list of params.json keys, or 'table'.",
)
@click.option(
    "--optimizer",
    default="gauss-newton",
    show_default=True,
    type=click.Choice(["gauss-newton", "lbfgs", "adam"]),
)
@click.option("--max-iter", default=100, show_default=True)
@click.option("--dt", type=float, default=None, help="Fixed step of the fit (s; default 0.01).")
@_RESAMPLE
@_MAX_GAP
@_OUT_DIR
@_NO_FIGURES
@_STRICT
def calibrate(
    campaign, params, table, free, optimizer, max_iter, dt, resample, max_gap, out, overwrite, **kw
):
    """Calibrate FREE parameters on a campaign; write calibration.json and figures."""
    from ._calibrate import calibrate as run
    from ._fit import SimSettings
    from ._fit_validity import check_fit
    from ._params import save_params

    no_figures, strict = kw["no_figures"], kw["strict"]
    try:
        model, tb = _load(params, table)
        camp, early = _campaign(campaign, model, tb, resample, max_gap)
        folder = outputs(out, overwrite, params=params, table=table, campaign=campaign)
        stage("calibrate", f"compiling; fitting {free} on {len(camp.records)} record(s)")
        res = run(
            model,
            camp,
            free=_split(free),
            table=tb,
            optimizer=optimizer,
            max_iter=max_iter,
            sim=None if dt is None else SimSettings(dt=dt),  # a load's R C_p / 16
            log=_log,
        )
    except (ValueError, RuntimeError) as e:  # a solver failure: the library's message
        _fail(e)
    folder.begin()
    if res.fit_status != "fitted":  # no valid model: the record of why, no params.json
        why = f"calibrate: no valid fit ({res.fit_status}): {res.adequacy['verdict']}"
        not_fitted(folder, os.path.join(out, "calibration.json"), res, early, why)
    msgs = list(dict.fromkeys(early + [str(i) for i in check_fit(res.model, camp, tb)]))
    _save(os.path.join(out, "calibration.json"), res, msgs)
    save_params(res.model, os.path.join(out, "params.json"))
    ftab = res.force_table()
    if ftab is not None:
        ftab.to_csv(os.path.join(out, "force_table.csv"))
    if not no_figures:
        from . import plots

        plots.calibration_figures(camp, res, ftab or tb, out)
    folder.finish()
    _warnings(msgs, strict, out, printed=early)
    d = res.to_dict() | {"warnings": msgs}
    click.echo(json.dumps({k: d[k] for k in _CALIBRATION_SUMMARY}))


def _import_figure_backend():
    import matplotlib.backends.backend_agg  # noqa: F401
    import matplotlib.figure  # noqa: F401


@main.command()
@_params()
@_TABLE
@click.option(
    "--U",
    "U",
    default="0.55:0.70:64",
    show_default=True,
    help="start:stop:count (ends included) or a comma list (m/s).",
)
@click.option(
    "--t1",
    default=None,
    type=float,
    help="Simulated time per lane (s); default 30, or 5 as the seed of --method orbit.",
)
@click.option(
    "--method",
    type=click.Choice(["transient", "orbit"]),
    default="transient",
    show_default=True,
    help="orbit: each lane's short transient seeds a periodic-orbit Newton solve.",
)
@_OUT_DIR
@_NO_FIGURES
@_STRICT
def sweep(params, table, U, t1, method, out, overwrite, no_figures, strict):
    """Sweep the flow speed (vmap, sharded over all devices); write sweep.json, sweep.npz."""
    from ._beside_lanes import beside_lanes
    from ._sweep import sweep as run

    Us = speeds(U)
    if not no_figures:
        beside_lanes(_import_figure_backend)
    try:
        model, tb = _load(params, table)
        folder = outputs(out, overwrite, params=params, table=table)
        if t1 is None:
            t1 = 5.0 if method == "orbit" else 30.0
        stage("sweep", f"compiling and running {len(Us)} lanes of {t1:g} s ({method})")
        res = run(model, Us, tb, t1=t1, method=method)
    except (ValueError, RuntimeError) as e:  # a solver failure: the library's message
        _fail(e)
    folder.begin()
    res.save_json(os.path.join(out, "sweep.json"))
    res.save_npz(os.path.join(out, "sweep.npz"))
    if not no_figures:
        from . import plots

        plots.sweep_figure(res, os.path.join(out, "sweep.png"))
    folder.finish()
    _warnings([m for w in res.warnings for m in w], strict, out)
    summary = {
        "lanes": len(res.status),
        "method_used": {m: res.method_used.count(m) for m in set(res.method_used)},
        "status": {s: res.status.count(s) for s in sorted(set(res.status))},
        "onset_velocity": res.onset_velocity,
        "divergence_velocity": res.divergence_velocity,
        "lanes_with_warnings": sum(1 for w in res.warnings if w),
    }
    click.echo(json.dumps(summary))


@main.command()
@click.argument("campaign", type=click.Path(exists=True, dir_okay=False))
@_params("Starting params.json.")
@_TABLE
@click.option(
    "--free",
    default=None,
    help="Comma list of keys calibrated throughout (default: the model's own coefficients).",
)
@click.option(
    "--candidates", default=None, help="Comma list of effects to try (default: all missing)."
)
@click.option("--window", default=10.0, show_default=True, help="Window (s) simulated and cut.")
@click.option("--transient", default=3.0, show_default=True, help="Simulated transient (s).")
@click.option("--dt", type=float, default=None, help="Fixed step (s; default 10 ms or finer).")
@click.option("--threshold", default=10.0, show_default=True, help="BIC drop that counts.")
@click.option("--max-effects", default=3, show_default=True)
@click.option(
    "--features",
    default="auto",
    show_default=True,
    help="Comma list of signature features in chi2 (log_frequency, log_amplitude, offset, "
    "h2, h3, lines), or 'auto': the harmonics only when a record carries them above its noise.",
)
@click.option(
    "--discover",
    is_flag=True,
    help="When the library leaves the data unexplained, learn the missing tip force and "
    "propose its closed form (diagnosis.json 'discovered', discovered_effects.py).",
)
@click.option("--discover-always", is_flag=True, help="--discover on explained data too (a check).")
@_RESAMPLE
@_MAX_GAP
@_OUT_DIR
@_NO_FIGURES
@_STRICT
def diagnose(campaign, params, table, free, candidates, out, overwrite, **settings):
    """Find the effects the model lacks; write diagnosis.json, params.json and figures."""
    from ._diagnose import DiagnoseSettings, DiscoverSettings
    from ._diagnose import diagnose as run
    from ._fit_validity import check_fit
    from ._params import save_params

    resample, max_gap = settings.pop("resample"), settings.pop("max_gap")
    no_figures, strict = settings.pop("no_figures"), settings.pop("strict")
    discover, always = settings.pop("discover"), settings.pop("discover_always")
    discover = DiscoverSettings(always=True) if always else discover
    features = settings.pop("features").strip()
    settings["features"] = None if features == "auto" else tuple(_split(features))
    try:
        model, tb = _load(params, table)
        camp, early = _campaign(campaign, model, tb, resample, max_gap)
        folder = outputs(out, overwrite, params=params, table=table, campaign=campaign)
        stage("diagnose", f"compiling; {len(camp.records)} record(s), the candidates in rounds")
        d = run(
            model,
            camp,
            tb,
            free=_split(free),
            candidates=_split(candidates),
            settings=DiagnoseSettings(**settings),
            log=_log,
            discover=discover,
        )
    except (ValueError, RuntimeError) as e:  # a solver failure: the library's message
        _fail(e)
    folder.begin()
    if d.adequacy.get("status") == "no signal":  # nothing fitted: the record of why only
        not_fitted(folder, os.path.join(out, "diagnosis.json"), d, early, f"diagnose: {d.verdict}")
    fit = check_fit(d.model, camp, tb, window=settings["window"] + settings["transient"])
    msgs = list(dict.fromkeys(early + [str(i) for i in fit]))
    _save(os.path.join(out, "diagnosis.json"), d, msgs)
    d.save_effects(out)
    save_params(d.model, os.path.join(out, "params.json"))
    if not no_figures:
        from . import plots

        plots.diagnosis_figures(d, out)
        if d.discovery_samples:
            plots.discovery_figure(d, os.path.join(out, "discovery.png"))
    folder.finish()
    _warnings(msgs, strict, out, printed=early)
    summary = {
        "named_effects": d.named_effects,
        "verdict": d.verdict,
        "adequacy": d.adequacy,
        "warnings": msgs,
    }
    click.echo(json.dumps(summary))


@main.command("continue")
@_params()
@_TABLE
@click.option(
    "--U",
    "U",
    required=True,
    help="START:STOP (m/s) of the continuation in U; with --param, one fixed speed.",
)
@click.option("--param", default="U", show_default=True, help="U or a params.json path.")
@click.option("--range", "prange", default=None, help="START:STOP of --param (SI units).")
@click.option("--n-steps", default=96, show_default=True, help="Fixed steps per period.")
@click.option("--ds-max", default=0.08, show_default=True, help="Largest arclength step.")
@click.option("--max-points", default=150, show_default=True)
@_OUT_DIR
@_NO_FIGURES
@_STRICT
def continue_cmd(params, table, U, param, prange, n_steps, ds_max, max_points, out, **flags):
    """Continue the branch of limit cycles; write branch.json and bifurcation.png."""
    from ._harvester_continuation import harvester_continuation

    try:
        rng, U_fixed = continuation_range(U, param, prange)
        model, tb = _load(params, table)
        folder = outputs(out, flags["overwrite"], params=params, table=table)
        stage("continue", f"compiling; the first orbit, then up to {max_points} points")
        br = harvester_continuation(
            model,
            rng,
            tb,
            param=param,
            U=U_fixed,
            n_steps=n_steps,
            ds_max=ds_max,
            max_points=max_points,
        )
    except (ValueError, RuntimeError) as e:  # a solver failure: the library's message
        _fail(e)
    folder.begin()
    kw = dict(amplitude_key="half_peak_to_peak_m", fundamental_key="amplitude_m")
    br.save_json(os.path.join(out, "branch.json"), **kw)
    if not flags["no_figures"]:
        from . import plots

        plots.bifurcation_diagram(br, os.path.join(out, "bifurcation.png"))
    folder.finish()
    kinds = [b["type"] for b in br.bifurcations]
    counts = {k: kinds.count(k) for k in dict.fromkeys(kinds)}
    summary = {
        "points": len(br.p),
        "stable": int(np.sum(br.stable)),
        "bifurcations": counts,
        "status": br.status,
    }
    click.echo(json.dumps(summary))
    _warnings(br.warnings, flags["strict"], out)


@main.command("infer-defaults")
@click.option(
    "--out",
    "out",
    default=None,
    type=click.Path(file_okay=False),
    help="Output folder (default: the package's data folder).",
)
@click.option("--overwrite", is_flag=True, help="Replace an earlier run's files in --out.")
def infer_defaults_cmd(out, overwrite):
    """Re-infer the embedded default data (beam width, VI mass, lift curve, record)."""
    from ._infer_defaults import infer_defaults

    # The package's own data (no --out) is tracked by git: no manifest there.
    folder = outputs(out, overwrite) if out is not None else None
    if folder:
        folder.begin()
    infer_defaults(out, log=_log)
    if folder:
        folder.finish()


@main.command()
@_params("params.json.")
@_TABLE
@click.option("--U", "U", default="0.63", show_default=True, help="Speed(s) (m/s), comma list.")
@click.option(
    "--free", default="electrical.R", show_default=True, help="Comma list of params.json paths."
)
@click.option(
    "--steps", default=30, show_default=True, help="Optimiser iterations (gradient-guided steps)."
)
@click.option("--t1", default=40.0, show_default=True, help="Transient per evaluation (s).")
@_OUT_DIR
@_NO_FIGURES
def optimize(params, table, U, free, steps, t1, out, overwrite, no_figures):
    """Maximise the mean electrical power by gradient; write optimize.json and figures.

    Without an electrical block in the params, the default PZT patch is attached; an open
    circuit (R null) starts from R = 1/(omega C_p) at the open-circuit frequency.
    """
    from ._design import DesignSettings, design_start, optimize_design
    from ._params import save_params

    try:
        model, tb = _load(params, table)
        Us = [float(v) for v in U.split(",") if v.strip()]
        if not Us or min(Us) <= 0:
            raise ValueError(f"--U must be positive speeds, got {U!r}")
        folder = outputs(out, overwrite, params=params, table=table)
        stage("optimize", f"compiling; {steps} steps of {t1:g}-s transients at {len(Us)} speed(s)")
        model = design_start(model, Us[0], tb, t1=t1, log=_log)
        settings = DesignSettings(steps=steps, t1=t1)
        res = optimize_design(model, Us, _split(free), tb, settings=settings, log=_log)
    except (ValueError, RuntimeError) as e:  # a solver failure: the library's message
        _fail(e)
    folder.begin()
    res.save(os.path.join(out, "optimize.json"))
    save_params(res.model, os.path.join(out, "params.json"))
    if not no_figures:
        from . import plots

        plots.design_figure(res, os.path.join(out, "optimize.png"))
    folder.finish()
    summary = {
        "parameters": res.parameters,
        "objective_W": res.objective_W,
        "baseline_W": res.baseline_W,
        "gain": res.gain,
        "grid_check_ok": all(g["confirmed"] for g in res.grid_check.values()),
        "active_constraints": [k for k, c in res.constraints.items() if c["active"]],
    }
    click.echo(json.dumps(summary))


if __name__ == "__main__":  # pragma: no cover
    main()
