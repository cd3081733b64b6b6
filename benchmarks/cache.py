"""The persistent compilation cache: a second `feh-jax` process against the first.

    python benchmarks/cache.py [--repeats 3] [--out bench_results]

For each command, a fresh empty cache folder (FEH_JAX_CACHE_DIR), then two processes one
after the other: the first compiles and fills the cache, the second loads from it. Reported:
the wall time of each (median over repeats) and their ratio, measured in this run. The
commands: `feh-jax sweep` of 128 lanes, and `feh-jax calibrate` of gamma and beta on the
reconstructed record from (1.5 gamma, 0.5 beta), the campaign `feh-jax reproduce` builds.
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


def _time(cmd, env):
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--out", default=str(ROOT / "bench_results"))
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="feh_jax_cache_bench_"))
    manifest, start = _campaign(work)
    exe = [sys.executable, "-c", "from feh_jax.cli import main; main()"]
    commands = {
        "sweep_128": exe + ["sweep", "--U", "0.55:0.70:128", "--out", str(work / "sw")],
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
        ],
    }
    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    )
    env.pop("FEH_JAX_NO_CACHE", None)
    results = {}
    for name, cmd in commands.items():
        first, second = [], []
        for k in range(args.repeats):
            cache = work / f"cache_{name}_{k}"
            e = dict(env, FEH_JAX_CACHE_DIR=str(cache))
            first.append(_time(cmd, e))
            second.append(_time(cmd, e))
            shutil.rmtree(cache, ignore_errors=True)
        results[name] = {
            "first_s": statistics.median(first),
            "second_s": statistics.median(second),
            "ratio": statistics.median(s / f for f, s in zip(first, second, strict=True)),
            "first_all_s": first,
            "second_all_s": second,
        }
        r = results[name]
        print(
            f"{name}: first {r['first_s']:.1f} s, second {r['second_s']:.1f} s, ratio {r['ratio']:.2f}"
        )
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "cache.json"), "w") as fh:
        json.dump({"repeats": args.repeats, "results": results}, fh, indent=2)
    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
