"""The robustness study of docs/robustness.md: one sweep per uncertainty model and remedy, then its tables.

    python examples/robustness_study.py [--seeds 16] [--out data/sweeps/robustness] [--only NAME ...]
        [--tables-only] [--copy-figures docs/figures]

Each study is one ``python -m pipeline sweep`` (printed before it runs) over a one-parameter grid, 100
trials of the four designs on the case study; ``--tables-only`` skips the sweeps and prints, from each
sweep's ``sweep_metrics.parquet``, the median [q25, q75] of the true-output RMSE at trials 20 and 99 per
grid point and design, as markdown.  ``--copy-figures DIR`` copies each sweep's ``fig_grid_rmse.png``
to ``DIR/robustness_NAME.png``.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
from pathlib import Path

import polars as pl

#: name -> (grid key, values, fixed --set assignments)
STUDIES = {
    "output_noise": ("uncertainty.output_noise", "0,0.003,0.01,0.03,0.1", []),
    "repeating_disturbance": ("uncertainty.repeating_disturbance.size", "0,0.1,0.3,1.0", []),
    "process_noise": ("uncertainty.process_noise", "0,0.003,0.01,0.03", []),
    "x0_std": ("uncertainty.x0_std", "0,0.03,0.1,0.3", []),
    "drift": ("uncertainty.drift", "0,0.001,0.003,0.01", []),
    "decay": ("update.decay_after", "null,10,20,40", ["uncertainty.output_noise=0.01"]),
    "q_input": (
        "update.q_filter.cutoff",
        "null,0.6,0.8,0.9",
        ["uncertainty.output_noise=0.01", "update.q_filter.target=input"],
    ),
    "q_update": ("update.q_filter.cutoff", "null,0.5,0.8", ["uncertainty.output_noise=0.01"]),
    "alpha": ("poilc.alpha", "0,1e-6,1e-4,1e-2", ["uncertainty.output_noise=0.01", "designs=[poilc]"]),
    "van_der_pol": (
        "uncertainty.output_noise",
        "0,0.01,0.03",
        ["plant.name=van_der_pol", "reference.name=van_der_pol"],
    ),
    "two_link_arm": (
        "uncertainty.output_noise",
        "0,0.003,0.01",
        ["plant.name=two_link_arm", "reference.name=two_link_arm", "designs=[poilc,ptype]"],
    ),
}
#: the metrics tables show, besides the true-output RMSE (the modelling error for the ``alpha`` study)
EXTRA_METRICS = {"alpha": "modelling_error"}
TRIALS = (20, 99)


def sweep_command(name: str, seeds: int, out: Path) -> list[str]:
    key, values, sets = STUDIES[name]
    cmd = [
        "python",
        "-m",
        "pipeline",
        "sweep",
        "--grid",
        f"{key}={values}",
        "--seeds",
        str(seeds),
        "--out",
        str(out / name),
        "--no-progress",
    ]
    for s in sets:
        cmd += ["--set", s]
    return cmd


def table(name: str, out: Path, metric: str = "rmse", trials=TRIALS) -> str:
    """Markdown: per grid point and design, the median [q25, q75] of ``metric`` (the true-output RMSE) at ``trials``."""
    key = STUDIES[name][0]
    stats = pl.read_parquet(out / name / "sweep_metrics.parquet")
    points = list(dict.fromkeys(stats["point"].to_list()))
    designs = [d for d in ("poilc", "ptype", "ddoilc", "ddpilc") if d in stats["design"].to_list()]
    head = f"| `{key}` | " + " | ".join(f"{d} k={t}" for d in designs for t in trials) + " |"
    lines = [head, "|" + "---|" * (1 + len(designs) * len(trials))]
    for p in points:
        cells = []
        for d in designs:
            for t in trials:
                r = stats.filter((pl.col("point") == p) & (pl.col("design") == d) & (pl.col("trial") == t))
                if not r.height or r[f"{metric}_median"][0] is None:
                    cells.append("-")
                else:
                    cells.append(
                        f"{r[f'{metric}_median'][0]:.3g} [{r[f'{metric}_q25'][0]:.2g}, {r[f'{metric}_q75'][0]:.2g}]"
                    )
        lines.append(f"| {p.partition('=')[2]} | " + " | ".join(cells) + " |")
    runs = sorted(set(stats["runs"].to_list()))
    count = f"{runs[0]}" if len(runs) == 1 else f"{runs[0]} to {runs[-1]}"
    return f"{name}: {metric} ({count} runs per point and design):\n\n" + "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=16)
    ap.add_argument("--out", type=Path, default=Path("data/sweeps/robustness"))
    ap.add_argument("--only", nargs="*", choices=sorted(STUDIES), default=None)
    ap.add_argument("--tables-only", action="store_true")
    ap.add_argument("--copy-figures", type=Path, default=None)
    ap.add_argument(
        "--trials",
        type=lambda text: tuple(int(k) for k in text.split(",")),
        default=TRIALS,
        help="trials of the tables, comma-separated (default 20,99)",
    )
    args = ap.parse_args(argv)
    names = args.only or list(STUDIES)
    for name in names:
        if not args.tables_only:
            cmd = sweep_command(name, args.seeds, args.out)
            print("$ " + " ".join(cmd), flush=True)
            done = subprocess.run([sys.executable, *cmd[1:]], stdout=subprocess.DEVNULL)
            if done.returncode:  # a run that failed (a diverged design) is recorded; its point still has the others
                print(f"(the sweep exited {done.returncode}: see {args.out / name}/sweep_runs.parquet)", flush=True)
        print(table(name, args.out, trials=args.trials) + "\n", flush=True)
        if name in EXTRA_METRICS:
            print(table(name, args.out, EXTRA_METRICS[name], args.trials) + "\n", flush=True)
        if args.copy_figures is not None:
            src = args.out / name / "figures" / "fig_grid_rmse.png"
            if src.is_file():
                args.copy_figures.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(src, args.copy_figures / f"robustness_{name}.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
