"""The persistent compilation cache: a second `feh-jax` process against the first.

    python benchmarks/cache.py [--repeats 3] [--out bench_results]

For each command, a fresh empty cache folder (FEH_JAX_CACHE_DIR), then two processes one
after the other: the first compiles and fills the cache, the second loads from it. Reported:
the wall time of each (median over repeats) and their ratio, measured in this run. The
commands: `feh-jax sweep` of 128 lanes, and `feh-jax calibrate` of gamma and beta on the
reconstructed record from (1.5 gamma, 0.5 beta), the campaign `feh-jax reproduce` builds.

Each process runs the CLI through `benchmarks/cli_profile.py`, which also records where its
time went (imports, tracing, lowering, compiling or loading, the rest); the breakdown of the
last repetition of each is written beside the times in `cache.json`.
"""

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _campaign(folder: Path):
    """The reconstructed record's campaign and the calibration's start (as in reproduce)."""
    import equinox as eqx

    import feh_jax as fj

    t, w = fj.reconstructed_record()
    camp = fj.Campaign("reconstructed", (fj.Record(t=t, w=w, U=fj.U_DEFAULT, name="fig4"),))
    manifest = fj.save_campaign(camp, folder / "camp")
    model = fj.default_model()
    g0, b0 = 1.5 * fj.PAPER["gamma"], 0.5 * fj.PAPER["beta"]
    start = eqx.tree_at(lambda h: (h.effects[1].gamma, h.effects[2].beta), model, (g0, b0))
    fj.save_params(start, folder / "start.json")
    return str(manifest), str(folder / "start.json")


def _time(cmd, env, report):
    t0 = time.perf_counter()
    subprocess.run(
        cmd[:2] + [str(report)] + cmd[2:],
        check=True,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    return time.perf_counter() - t0


def _breakdown(report):
    """The stages of one process (s): imports, trace, lower, compile or load, the rest."""
    d = json.loads(Path(report).read_text())
    stages = {k: v["seconds"] for k, v in d["jax"].items() if k in ("trace", "lower")}
    stages["compile_or_load"] = d["jax"].get("compile_or_load", {}).get("seconds", 0.0)
    out = {"imports": d["import_jax_s"] + d["import_feh_jax_s"] + d["import_cli_s"]}
    out.update(stages)
    out["execution_and_host"] = d["command_s"] - sum(stages.values())
    out["programs"] = d["jax"].get("compile_or_load", {}).get("count", 0)
    out["traced"] = d["jax"].get("trace", {}).get("count", 0)
    out["cache"] = d["events"]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "bench_results"))
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="feh_jax_cache_bench_"))
    manifest, start = _campaign(work)
    exe = [sys.executable, str(ROOT / "benchmarks" / "cli_profile.py")]
    commands = {
        # --overwrite: each repeat writes into the same folder.
        "sweep_128": exe
        + ["sweep", "--U", "0.55:0.70:128", "--out", str(work / "sw"), "--overwrite"],
        "calibrate_reconstructed": exe
        + [
            "calibrate",
            manifest,
            "--params",
            start,
            "--free",
            "gamma,beta",
            "--out",
            str(work / "cal"),
            "--overwrite",
        ],
    }
    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    )
    # The CLI's defaults: the cache and its stored (jax.export) programs on.
    env.pop("FEH_JAX_NO_CACHE", None)
    env.pop("FEH_JAX_STORE_PROGRAMS", None)
    results = {}
    for name, cmd in commands.items():
        first, second = [], []
        for k in range(args.repeats):
            cache = work / f"cache_{name}_{k}"
            e = dict(env, FEH_JAX_CACHE_DIR=str(cache))
            first.append(_time(cmd, e, work / "first.json"))
            second.append(_time(cmd, e, work / "second.json"))
            shutil.rmtree(cache, ignore_errors=True)
        results[name] = {
            "first_s": statistics.median(first),
            "second_s": statistics.median(second),
            "ratio": statistics.median(s / f for f, s in zip(first, second, strict=True)),
            "first_all_s": first,
            "second_all_s": second,
            "first_breakdown_s": _breakdown(work / "first.json"),
            "second_breakdown_s": _breakdown(work / "second.json"),
        }
        r = results[name]
        print(
            f"{name}: first {r['first_s']:.1f} s, second {r['second_s']:.1f} s, ratio {r['ratio']:.2f}"
        )
        for which in ("first", "second"):
            b = r[f"{which}_breakdown_s"]
            print(
                f"  {which}: "
                + ", ".join(f"{k} {v:.2f}" for k, v in b.items() if isinstance(v, float))
                + f"; {b['programs']} programs, {b['traced']} traced, cache {b['cache']}"
            )
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "cache.json"), "w") as fh:
        json.dump({"repeats": args.repeats, "results": results}, fh, indent=2)
    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
