"""The `feh-jax` command line (click). Every command writes machine-readable JSON or CSV."""

from __future__ import annotations

import csv
import json
import os
import sys

import click
import numpy as np


def _log(msg):
    click.echo(msg, err=True)


def _load(params, table):
    from ._defaults import default_model, default_table
    from ._force_table import ForceTable
    from ._params import load_params

    model = load_params(params) if params else default_model()
    tb = ForceTable.from_csv(table) if table else default_table()
    return model, tb


def _fail(e):
    raise click.ClickException(str(e))


@click.group()
@click.version_option(package_name="feh_jax")
def main():
    """feh_jax: cantilever flow energy harvesters with C-shaped vibration inducers."""


@main.command()
@click.option(
    "--out", "out", required=True, type=click.Path(file_okay=False), help="Output folder."
)
@click.option("--t1", default=45.0, show_default=True, help="Simulated time (s).")
@click.option("--no-figures", is_flag=True, help="Skip the figures.")
def reproduce(out, t1, no_figures):
    """Run the paper's model on the embedded default data; write reproduce.json and figures."""
    from ._reproduce import format_table
    from ._reproduce import reproduce as run

    res = run(out, t1=t1, figures=not no_figures, log=_log)
    click.echo(format_table(res))
    _log(f"wrote {os.path.join(out, 'reproduce.json')} ({res['wall_time_s']:.1f} s)")


@main.command()
@click.option(
    "--out", "out", required=True, type=click.Path(file_okay=False), help="Output folder."
)
def defaults(out):
    """Write the default params.json and force_table.csv."""
    from ._defaults import default_model, default_table
    from ._params import save_params

    os.makedirs(out, exist_ok=True)
    save_params(default_model(), os.path.join(out, "params.json"))
    default_table().to_csv(os.path.join(out, "force_table.csv"))
    _log(f"wrote {out}/params.json and {out}/force_table.csv")


@main.command()
@click.option(
    "--params",
    type=click.Path(exists=True, dir_okay=False),
    help="params.json (default: embedded).",
)
@click.option(
    "--table",
    type=click.Path(exists=True, dir_okay=False),
    help="Force table CSV (default: embedded).",
)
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
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False), help="Output CSV.")
def simulate(params, table, U, t1, w0, v0, fs, fixed_step, out):
    """Simulate one run; write t,w (s, m) and the other sampled outputs as CSV."""
    from ._simulate import simulate as sim

    try:
        if not U > 0:
            raise ValueError(f"--U must be > 0, got {U}")
        model, tb = _load(params, table)
        traj = sim(
            model,
            tb,
            U,
            t1=t1,
            fs=fs,
            w0=w0,
            v0=v0,
            adaptive=fixed_step is None,
            dt=fixed_step or 2e-3,
            throw=False,
        )
    except ValueError as e:
        _fail(e)
    if int(traj.result) != 0:
        _fail(f"solver failed (diffrax result code {int(traj.result)})")
    cols = ["w", "dw", "rotation", "alpha_r", "U_r", "F_l", "F_t", "P_f_to_VI"]
    with open(out, "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(["t"] + cols)
        data = np.stack([np.asarray(traj.t)] + [np.asarray(traj.out[c]) for c in cols], 1)
        for row in data:
            wr.writerow([f"{v:.10g}" for v in row])
    summary = {
        "samples": int(len(traj.t)),
        "fraction_outside_table": float(traj.fraction_outside_table),
        "max_abs_alpha_r_deg": float(np.rad2deg(traj.max_abs_alpha_r)),
    }
    click.echo(json.dumps(summary))


def _parse_U(spec: str):
    try:
        if ":" in spec:
            a, b, n = spec.split(":")
            n = int(n)
            if n < 1:
                raise ValueError
            return np.linspace(float(a), float(b), n)
        return np.array([float(v) for v in spec.split(",")])
    except ValueError:
        raise click.BadParameter(
            f"expected start:stop:count or a comma list, got {spec!r}"
        ) from None


@main.command()
@click.argument("campaign", type=click.Path(exists=True, dir_okay=False))
@click.option(
    "--params", type=click.Path(exists=True, dir_okay=False), help="Starting params.json."
)
@click.option("--table", type=click.Path(exists=True, dir_okay=False), help="Force table CSV.")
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
@click.option("--resample", is_flag=True, help="Resample unevenly sampled records.")
@click.option("--out", "out", required=True, type=click.Path(file_okay=False))
@click.option("--no-figures", is_flag=True)
def calibrate(campaign, params, table, free, optimizer, max_iter, resample, out, no_figures):
    """Calibrate FREE parameters on a campaign; write calibration.json and figures."""
    from ._calibrate import calibrate as run
    from ._data import load_campaign
    from ._params import save_params

    try:
        camp = load_campaign(campaign, resample=resample)
        model, tb = _load(params, table)
        res = run(
            model,
            camp,
            free=[f.strip() for f in free.split(",") if f.strip()],
            table=tb,
            optimizer=optimizer,
            max_iter=max_iter,
            log=_log,
        )
    except ValueError as e:
        _fail(e)
    os.makedirs(out, exist_ok=True)
    res.save(os.path.join(out, "calibration.json"))
    save_params(res.model, os.path.join(out, "params.json"))
    ftab = res.force_table()
    if ftab is not None:
        ftab.to_csv(os.path.join(out, "force_table.csv"))
    if not no_figures:
        from . import plots

        plots.calibration_figures(camp, res, ftab or tb, out)
    click.echo(
        json.dumps(
            {
                k: res.to_dict()[k]
                for k in ("parameters", "uncertainty", "loss_initial", "loss_final", "wall_time_s")
            }
        )
    )


@main.command()
@click.option("--params", type=click.Path(exists=True, dir_okay=False))
@click.option("--table", type=click.Path(exists=True, dir_okay=False))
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
@click.option("--out", "out", required=True, type=click.Path(file_okay=False))
@click.option("--no-figures", is_flag=True)
def sweep(params, table, U, t1, method, out, no_figures):
    """Sweep the flow speed (vmap, sharded over all devices); write sweep.json, sweep.npz."""
    from ._sweep import sweep as run

    Us = _parse_U(U)
    try:
        model, tb = _load(params, table)
        if t1 is None:
            t1 = 5.0 if method == "orbit" else 30.0
        res = run(model, tb, U=Us, t1=t1, method=method)
    except ValueError as e:
        _fail(e)
    os.makedirs(out, exist_ok=True)
    res.save_json(os.path.join(out, "sweep.json"))
    res.save_npz(os.path.join(out, "sweep.npz"))
    if not no_figures:
        from . import plots

        plots.sweep_figure(res, os.path.join(out, "sweep.png"))
    counts = {s: res.status.count(s) for s in sorted(set(res.status))}
    click.echo(
        json.dumps(
            {
                "lanes": len(res.status),
                "method_used": {m: res.method_used.count(m) for m in set(res.method_used)},
                "status": counts,
                "onset_velocity": res.onset_velocity,
                "divergence_velocity": res.divergence_velocity,
            }
        )
    )


@main.command()
@click.argument("campaign", type=click.Path(exists=True, dir_okay=False))
@click.option(
    "--params", type=click.Path(exists=True, dir_okay=False), help="Starting params.json."
)
@click.option("--table", type=click.Path(exists=True, dir_okay=False), help="Force table CSV.")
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
@click.option("--threshold", default=10.0, show_default=True, help="BIC drop that counts.")
@click.option("--max-effects", default=3, show_default=True)
@click.option("--resample", is_flag=True, help="Resample unevenly sampled records.")
@click.option("--out", "out", required=True, type=click.Path(file_okay=False))
@click.option("--no-figures", is_flag=True)
def diagnose(
    campaign,
    params,
    table,
    free,
    candidates,
    window,
    transient,
    threshold,
    max_effects,
    resample,
    out,
    no_figures,
):
    """Find the effects the model lacks; write diagnosis.json, params.json and figures."""
    from ._data import load_campaign
    from ._diagnose import DiagnoseSettings
    from ._diagnose import diagnose as run
    from ._params import save_params

    def split(x):
        return None if x is None else [f.strip() for f in x.split(",") if f.strip()]

    try:
        camp = load_campaign(campaign, resample=resample)
        model, tb = _load(params, table)
        d = run(
            model,
            camp,
            tb,
            free=split(free),
            candidates=split(candidates),
            settings=DiagnoseSettings(
                window=window, transient=transient, threshold=threshold, max_effects=max_effects
            ),
            log=_log,
        )
    except ValueError as e:
        _fail(e)
    os.makedirs(out, exist_ok=True)
    d.save(os.path.join(out, "diagnosis.json"))
    save_params(d.model, os.path.join(out, "params.json"))
    if not no_figures:
        from . import plots

        plots.diagnosis_figures(d, out)
    click.echo(json.dumps({"named_effects": d.named_effects, "verdict": d.verdict}))


@main.command("continue")
@click.option("--params", type=click.Path(exists=True, dir_okay=False))
@click.option("--table", type=click.Path(exists=True, dir_okay=False))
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
@click.option("--out", "out", required=True, type=click.Path(file_okay=False))
@click.option("--no-figures", is_flag=True)
def continue_cmd(params, table, U, param, prange, n_steps, ds_max, max_points, out, no_figures):
    """Continue the branch of limit cycles; write branch.json and bifurcation.png."""
    from ._continuation import harvester_continuation

    def span(spec, what):
        try:
            a, b = (float(v) for v in spec.split(":"))
        except (ValueError, AttributeError):
            raise click.BadParameter(f"{what}: expected START:STOP, got {spec!r}") from None
        if a == b:
            raise click.BadParameter(f"{what}: START and STOP must differ")
        return a, b

    try:
        if param == "U":
            rng, U_fixed = span(U, "--U"), None
        else:
            if prange is None:
                raise click.BadParameter("--param needs --range START:STOP")
            rng = span(prange, "--range")
            try:
                U_fixed = float(U)
            except ValueError:
                raise click.BadParameter("with --param, --U is one speed (m/s)") from None
        model, tb = _load(params, table)
        br = harvester_continuation(
            model,
            tb,
            rng,
            param=param,
            U=U_fixed,
            n_steps=n_steps,
            ds_max=ds_max,
            max_points=max_points,
        )
    except ValueError as e:
        _fail(e)
    os.makedirs(out, exist_ok=True)
    br.save_json(os.path.join(out, "branch.json"), amplitude_key="amplitude_m")
    if not no_figures:
        from . import plots

        plots.bifurcation_diagram(br, os.path.join(out, "bifurcation.png"))
    counts = {}
    for b in br.bifurcations:
        counts[b["type"]] = counts.get(b["type"], 0) + 1
    click.echo(
        json.dumps(
            {
                "points": len(br.p),
                "stable": int(np.sum(br.stable)),
                "bifurcations": counts,
                "status": br.status,
            }
        )
    )


@main.command("infer-defaults")
@click.option(
    "--out",
    "out",
    default=None,
    type=click.Path(file_okay=False),
    help="Output folder (default: the package's data folder).",
)
def infer_defaults_cmd(out):
    """Re-infer the embedded default data (beam width, VI mass, lift curve, record)."""
    from ._infer_defaults import infer_defaults

    infer_defaults(out, log=_log)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
