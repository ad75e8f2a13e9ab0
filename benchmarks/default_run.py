"""Where the time of the default run goes.

    python benchmarks/default_run.py [--repeat 3]

Times, on the defaults of ``params.yaml`` (four designs, 100 trials, N = 50),
each in fresh processes and the median over ``--repeat``: ``python -m pipeline
run`` as a user runs it (wall), ``python -m pipeline analyse`` of that run
(wall), the import of the command line, and, inside one process, the trials
(per stage, from the manifest), the analysis, the figures and the timeline.
Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PHASES = r"""
import json, sys, time
from pathlib import Path
t0 = time.perf_counter()
from pipeline.resources import single_threaded_blas_by_default
single_threaded_blas_by_default()
from pipeline.config import load_config
from pipeline.execution.trials import run
t1 = time.perf_counter()
out = Path(sys.argv[1])
config, source = load_config(None, [f"out={out}"])
run(config, source, force=True, show_progress=False)
t2 = time.perf_counter()
from pipeline.analysis.tables import analyse, write_tables
tables = analyse(out); write_tables(out, tables)
t3 = time.perf_counter()
from pipeline.outputs.figures import draw_figures
draw_figures(tables.metrics, tables.samples, tables.bounds, out / "figures")
t4 = time.perf_counter()
from pipeline.execution.postrun import write_view
write_view(out, tables.metrics)
t5 = time.perf_counter()
print(json.dumps({"imports": t1 - t0, "trials": t2 - t1, "analysis": t3 - t2, "figures": t4 - t3, "view": t5 - t4}))
"""


def wall(cmd: list[str], env: dict) -> float:
    t = time.perf_counter()
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed: {done.stderr}")
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    env = {
        k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
    }
    env["PYTHONPATH"] = str(ROOT)
    py = sys.executable
    rows: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "paper"
        for _ in range(args.repeat):
            rows.setdefault("`python -m pipeline run` (wall)", []).append(
                wall([py, "-m", "pipeline", "run", "--out", str(out), "--force", "--no-progress"], env)
            )
            rows.setdefault("`python -m pipeline analyse RUN_DIR` (wall)", []).append(
                wall([py, "-m", "pipeline", "analyse", str(out)], env)
            )
            rows.setdefault("import of the command line", []).append(wall([py, "-c", "import pipeline.cli"], env))
            done = subprocess.run(
                [py, "-c", PHASES, str(out / "phases")], cwd=ROOT, env=env, capture_output=True, text=True
            )
            if done.returncode != 0:
                raise SystemExit(done.stderr)
            phases = json.loads(done.stdout.strip().splitlines()[-1])
            stages: dict[str, float] = {}
            for entry in json.loads((out / "phases" / "manifest.json").read_text())["designs"].values():
                for stage, secs in entry["stage_seconds"].items():
                    stages[stage] = stages.get(stage, 0.0) + secs
            for name, secs in phases.items():
                rows.setdefault(f"in one process: {name}", []).append(secs)
            for stage, secs in stages.items():
                rows.setdefault(f"  trials: {stage} (all designs)", []).append(secs)
    print("| what | seconds (median) | runs |")
    print("|---|---|---|")
    for name, values in rows.items():
        print(f"| {name} | {statistics.median(values):.2f} | {', '.join(f'{v:.2f}' for v in values)} |")


if __name__ == "__main__":
    main()
