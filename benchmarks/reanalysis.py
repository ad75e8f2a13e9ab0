"""What re-analysis costs, as four ratios measured side by side in one run (docs/performance.md,
section 7): re-analysis against re-simulation, growth with the trials, incremental re-analysis
through the analysis cache, long trials.

    python benchmarks/reanalysis.py [--repeat 3] [--only 1,2,3,4] [--out DIR] [--storage auto,full]

Every time is the wall time of a command as a user runs it (``python -m pipeline ...`` in a fresh
process), the median over ``--repeat`` runs where it says so; the targets are ratios, each measured
within this one run of the script (the machine is shared: absolute times drift between minutes).
``analyse`` is timed *cold* (the run's analysis caches, ``RUN_DIR/<design>.cache.npz``, deleted
first: everything computed from the logs) unless the row says warm or incremental.

1. the default case study: ``run --log-only``, ``analyse`` (cold and warm), ``run``;
2. ``analyse`` of DDOILC runs of 100 and 1600 trials; a 3000-trial run of POILC and DDOILC, with
   and without its analysis (``run`` against ``run --log-only``);
3. a 400-trial run of POILC and DDOILC extended by one trial (``run --resume --set trials=401``):
   ``analyse`` through the cache of the 400-trial analysis against ``analyse`` with no cache, and
   whether their tables are the same, cell by cell;
4. the long-trial case (``benchmarks/long_trial.yaml``): ``analyse`` against ``run --log-only``,
   with the peak resident memory of each (``/usr/bin/time``); ``--storage auto,full`` measures it
   with the gains logged in full too (``poilc.gain_storage: full``: 530 MB of log, nothing restored).

Prints one Markdown table per target.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ENV = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
ENV["PYTHONPATH"] = str(ROOT)


def pipeline(*args, memory: bool = False) -> tuple[float, float | None]:
    """Wall seconds (and with ``memory`` the peak resident MB) of ``python -m pipeline ARGS``."""
    cmd = [sys.executable, "-m", "pipeline", *map(str, args)]
    if memory and Path("/usr/bin/time").exists():
        cmd = ["/usr/bin/time", "-f", "%M", *cmd]
    t = time.perf_counter()
    done = subprocess.run(cmd, cwd=ROOT, env=ENV, capture_output=True, text=True)
    seconds = time.perf_counter() - t
    if done.returncode not in (0, 1):
        raise SystemExit(f"{' '.join(cmd)} failed: {done.stderr.strip()}")
    peak = None
    if memory and Path("/usr/bin/time").exists():
        peak = int(done.stderr.strip().splitlines()[-1]) / 1024
    return seconds, peak


def run(out: Path, *sets: str, log_only: bool = True, resume: bool = False) -> float:
    args = ["run", "--out", out, "--no-progress", *(["--resume"] if resume else ["--force"])]
    args += [a for kv in sets for a in ("--set", kv)] + (["--log-only"] if log_only else [])
    return pipeline(*args)[0]


def drop_caches(run_dir: Path) -> None:
    for p in run_dir.glob("*.cache.npz"):
        p.unlink()


def analyse(run_dir: Path, cold: bool = True) -> float:
    if cold:
        drop_caches(run_dir)
    return pipeline("analyse", run_dir)[0]


def median(values: list[float]) -> float:
    return statistics.median(values)


def shown(values: list[float]) -> str:
    return f"{median(values):.2f} ({', '.join(f'{v:.2f}' for v in values)})"


def same_tables(a: Path, b: Path) -> bool:
    import polars as pl

    return all(
        pl.read_parquet(a / f"{n}.parquet").equals(pl.read_parquet(b / f"{n}.parquet"), null_equal=True)
        for n in ("metrics", "samples", "bounds")
    )


def target_1(tmp: Path, repeat: int) -> None:
    out = tmp / "paper"
    times: dict[str, list[float]] = {}
    for _ in range(repeat):
        times.setdefault("run --log-only", []).append(run(out))
        times.setdefault("analyse (cold)", []).append(analyse(out))
        times.setdefault("analyse (warm: the cache of the analyse before)", []).append(analyse(out, cold=False))
        times.setdefault("run (the full run: tables, figures, timeline)", []).append(run(out, log_only=False))
    base = median(times["run --log-only"])
    print("\n### 1. The default case study (four designs, 100 trials)\n")
    print("| command | seconds, median (runs) | / `run --log-only` |")
    print("|---|---|---|")
    for name, values in times.items():
        print(f"| `{name}` | {shown(values)} | {median(values) / base:.2f} |", flush=True)


def target_2(tmp: Path, repeat: int) -> None:
    print("\n### 2. Growth with the trials\n")
    print("| run | command | seconds, median (runs) | ratio |")
    print("|---|---|---|---|")
    small, large = tmp / "ddoilc-100", tmp / "ddoilc-1600"
    run(small, "designs=[ddoilc]", "trials=100")
    run(large, "designs=[ddoilc]", "trials=1600")
    a100 = [analyse(small) for _ in range(repeat)]
    a1600 = [analyse(large) for _ in range(repeat)]
    print(f"| DDOILC, 100 trials | `analyse` | {shown(a100)} | |")
    print(
        f"| DDOILC, 1600 trials | `analyse` | {shown(a1600)} | {median(a1600) / median(a100):.1f} x the 100 trials' |",
        flush=True,
    )
    big = tmp / "two-3000"
    sets = ("designs=[poilc, ddoilc]", "trials=3000")
    n = max(1, repeat // 2)
    log_only = [run(big, *sets) for _ in range(n)]
    full = [run(big, *sets, log_only=False) for _ in range(n)]
    print(f"| POILC + DDOILC, 3000 trials | `run --log-only` | {shown(log_only)} | |")
    print(
        f"| POILC + DDOILC, 3000 trials | `run` | {shown(full)} | {median(full) / median(log_only):.2f} x `--log-only` |",
        flush=True,
    )


def target_3(tmp: Path, repeat: int) -> None:
    base = tmp / "two-400"
    sets = ["designs=[poilc, ddoilc]"]
    run(base, *sets, "trials=400")
    analyse(base)  # leaves the 400-trial analysis's cache
    incremental, fresh, same = [], [], []
    for i in range(repeat):
        grown = tmp / f"two-401-{i}"
        shutil.copytree(base, grown)
        run(grown, *sets, "trials=401", resume=True)
        incremental.append(analyse(grown, cold=False))
        kept = tmp / f"tables-{i}"
        kept.mkdir()
        for name in ("metrics", "samples", "bounds"):
            shutil.copy2(grown / f"{name}.parquet", kept / f"{name}.parquet")
        fresh.append(analyse(grown))
        same.append(same_tables(kept, grown))
    print("\n### 3. Incremental: a 400-trial run of POILC and DDOILC extended to 401 trials\n")
    print("| command | seconds, median (runs) | ratio |")
    print("|---|---|---|")
    print(
        f"| `analyse` with the 400 trials' cache (incremental) | {shown(incremental)} | "
        f"{median(incremental) / median(fresh):.2f} x fresh |"
    )
    print(f"| `analyse` without a cache (fresh) | {shown(fresh)} | |")
    print(
        f"\nTables of the incremental and the fresh analysis identical, cell by cell: {all(same)} ({repeat} of {repeat})"
        if all(same)
        else f"\n**Tables differ** in {same.count(False)} of {repeat} runs",
        flush=True,
    )


def target_4(tmp: Path, storages: list[str]) -> None:
    """The long-trial case, once per ``poilc.gain_storage`` of ``storages`` (``auto`` is the default:
    digest-only gains at this size; ``full`` logs ``P`` and ``L``, so that nothing is restored)."""
    print("\n### 4. Long trials (N = 2000, 10 POILC trials)\n")
    print("| `poilc.gain_storage` | command | seconds | peak memory (MB) |")
    print("|---|---|---|---|")
    for storage in storages:
        out = tmp / f"long-{storage}"
        seconds, peak = pipeline(
            "run",
            "--params",
            ROOT / "benchmarks/long_trial.yaml",
            "--out",
            out,
            "--force",
            "--no-progress",
            "--log-only",
            "--set",
            f"poilc.gain_storage={storage}",
            memory=True,
        )
        drop_caches(out)
        a_seconds, a_peak = pipeline("analyse", out, memory=True)
        print(
            f"| {storage} | `run --params benchmarks/long_trial.yaml --log-only` | {seconds:.1f} | {peak or float('nan'):.0f} |"
        )
        print(
            f"| {storage} | `analyse` (cold) | {a_seconds:.1f} ({a_seconds / seconds:.2f} x the run) | "
            f"{a_peak or float('nan'):.0f} |",
            flush=True,
        )
        shutil.rmtree(out, ignore_errors=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--only", default="1,2,3,4", help="targets to measure, comma-separated")
    ap.add_argument("--out", type=Path, default=None, help="where the runs go (default: a temporary directory)")
    ap.add_argument(
        "--storage",
        default="auto",
        help="target 4: poilc.gain_storage values, comma-separated "
        "(auto: digest-only gains at N = 2000; full: P and L logged, about 55 MB a trial)",
    )
    args = ap.parse_args()
    targets = {int(t) for t in args.only.split(",")}
    with tempfile.TemporaryDirectory(dir=args.out) as tmp:
        tmp = Path(tmp)
        if 1 in targets:
            target_1(tmp, args.repeat)
        if 3 in targets:
            target_3(tmp, args.repeat)
        if 2 in targets:
            target_2(tmp, args.repeat)
        if 4 in targets:
            target_4(tmp, args.storage.split(","))


if __name__ == "__main__":
    main()
