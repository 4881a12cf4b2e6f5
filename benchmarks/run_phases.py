"""Where a small `voi-sweep run` spends its wall time, phase by phase.

    python benchmarks/run_phases.py [--thetas 40] [--rounds 3] [--workers 2]

Runs benchmarks/tiny_cli.py's tiny sweep with `voi-sweep run --quiet` into a fresh
folder, once a round, each time in a new process that calls the command's own entry
point with timers around its steps (nothing else is changed), and prints the median of
each phase over the rounds:

* python: the interpreter's start;
* the command's modules, its settings and the sweep file, read and checked before any
  cluster starts;
* the cluster: the embedded LocalCluster's start, whose workers import the cells' code
  (the command meanwhile imports the coordinator, opens the store and imports the figures);
* the run: the coordinator's ``run``, the cells and their writes;
* the figures, drawn while the cluster closes, and the table;
* the exit: from the table to the process's end.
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

from tiny_cli import SWEEP  # beside this file

PHASES = ("python", "the modules, settings and sweep file", "the cluster", "the run",
          "the figures and the table", "the exit")


CHILD = """
import json, sys, time
marks = {"command": time.time()}
import service.cli as cli
import service.coordinator as coordinator


def timed(module, name, start=None, end=None):
    inner = getattr(module, name)

    def wrapper(*args, **kwargs):
        if start:
            marks.setdefault(start, time.time())
        try:
            return inner(*args, **kwargs)
        finally:
            if end:
                marks[end] = time.time()
    setattr(module, name, wrapper)


timed(cli, "_run_client", start="cluster")
timed(coordinator, "run", start="run", end="run done")
timed(cli, "summary_table", end="table")
marks_path, sys.argv = sys.argv[1], ["voi-sweep", *sys.argv[2:]]
try:
    cli.main()
finally:
    open(marks_path, "w").write(json.dumps(marks))
"""
"""``voi-sweep``'s entry point with timers around its steps, run by ``python -c`` (so that
the cluster's worker processes, which Python starts afresh, do not run this file)."""


def one_run(thetas: int, workers: int, folder: Path) -> list[float]:
    """Seconds of each of ``PHASES`` for one run of the tiny sweep over ``thetas`` thetas."""
    spec = folder / f"tiny{thetas}.json"
    spec.write_text(json.dumps({**SWEEP, "theta": {"start": 0.1, "stop": 10, "num": thetas}}))
    marks_path = folder / "marks.json"
    out = folder / f"out-{time.monotonic_ns()}"
    started = time.time()
    subprocess.run([sys.executable, "-c", CHILD, str(marks_path), "run", str(spec), "--out", str(out),
                    "--workers", str(workers), "--quiet"], check=True, stdout=subprocess.DEVNULL, cwd=folder)
    ended = time.time()
    marks = json.loads(marks_path.read_text())
    edges = [started, marks["command"], marks["cluster"], marks["run"], marks["run done"], marks["table"], ended]
    return [b - a for a, b in zip(edges, edges[1:])]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--thetas", type=int, default=40)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as scratch:
        runs = [one_run(args.thetas, args.workers, Path(scratch)) for _ in range(args.rounds)]
    print(f"voi-sweep run --workers {args.workers} on {args.thetas} tiny cells, {args.rounds} rounds, "
          f"load {os.getloadavg()[0]:.1f}; medians (and each round), s")
    for p, phase in enumerate(PHASES):
        values = [run[p] for run in runs]
        print(f"{phase:<37} {statistics.median(values):6.2f}   " + ", ".join(f"{v:.2f}" for v in values))
    totals = [sum(run) for run in runs]
    print(f"{'the whole command':<37} {statistics.median(totals):6.2f}   " + ", ".join(f"{v:.2f}" for v in totals))


if __name__ == "__main__":
    main()
