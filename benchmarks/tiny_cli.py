"""Tiny cells through the CLI, paired against a baseline checkout in the same run (issue 29).

    python benchmarks/tiny_cli.py [--base /work/base] [--rounds 3] [--workers 2]

A scalar plant (A = 0.9, B = C = W = V = Q = R = 1) with ``monte_carlo: {policies: [voi],
trials: 10, horizon: 20}``, swept over 40 and over 400 thetas in 0.1-10, each run by
``voi-sweep run --workers N --quiet`` from the shell into a fresh folder, as a new user
would: the wall of the whole command (imports, the cluster, the cells, the figures,
closing). The throughput is 360 / (t400 - t40) cells/s, which the fixed cost cancels
out of; the 40-cell wall is that fixed cost plus 40 cells. The rounds alternate this
checkout and the baseline (each with its own venv's ``voi-sweep``), so that both see
the same load; medians are printed with their ratio.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]

SWEEP = {
    "name": "tiny",
    "systems": [{"label": "scalar", "A": [[0.9]], "B": [[1]], "C": [[1]], "W": [[1]], "V": [[1]], "Q": [[1]],
                 "R": [[1]]}],
    "monte_carlo": {"policies": ["voi"], "trials": 10, "horizon": 20},
}


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)  # the workers too: each is waited for
    return usage.ru_utime + usage.ru_stime


def wall(checkout: Path, thetas: int, workers: int, folder: Path) -> tuple[float, float]:
    """Seconds of ``voi-sweep run`` of the tiny sweep over ``thetas`` thetas, from the shell:
    wall, and CPU of the command and its workers."""
    spec = folder / f"tiny{thetas}.json"
    spec.write_text(json.dumps({**SWEEP, "theta": {"start": 0.1, "stop": 10, "num": thetas}}))
    out = folder / f"out-{checkout.name}-{thetas}-{time.monotonic_ns()}"
    command = [str(checkout / ".venv" / "bin" / "voi-sweep"), "run", str(spec), "--out", str(out),
               "--workers", str(workers), "--quiet"]
    environment = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
    started, cpu = time.perf_counter(), _children_cpu()
    subprocess.run(command, check=True, cwd=folder, env=environment, stdout=subprocess.DEVNULL)
    return time.perf_counter() - started, _children_cpu() - cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", default="/work/base", help="the baseline checkout (with its .venv)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    checkouts = {"this": HERE, "base": Path(args.base)}
    times = {(name, n): [] for name in checkouts for n in (40, 400)}
    cpus = {(name, n): [] for name in checkouts for n in (40, 400)}
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch)
        for round_ in range(args.rounds):
            order = list(checkouts.items()) if round_ % 2 == 0 else list(checkouts.items())[::-1]
            for name, checkout in order:
                for n in (40, 400):
                    seconds, cpu = wall(checkout, n, args.workers, folder)
                    times[name, n].append(seconds)
                    cpus[name, n].append(cpu)
                    print(f"round {round_}: {name} {n} thetas {seconds:.2f} s, {cpu:.2f} s CPU", file=sys.stderr)
    print(f"voi-sweep run --workers {args.workers}, {args.rounds} rounds, cpus {os.cpu_count()}, "
          f"load {os.getloadavg()[0]:.1f}")
    print(f"{'checkout':<8} {'t40 s':>8} {'t400 s':>8} {'cells/s':>8}   (medians; cells/s = 360 / (t400 - t40))")
    rates = {}
    for name in checkouts:
        t40, t400 = (statistics.median(times[name, n]) for n in (40, 400))
        per_round = [360 / (b - a) for a, b in zip(times[name, 40], times[name, 400])]
        rates[name] = 360 / (t400 - t40)
        print(f"{name:<8} {t40:>8.2f} {t400:>8.2f} {rates[name]:>8.1f}   per round: "
              + ", ".join(f"{r:.1f}" for r in per_round))
    print("CPU seconds of the command and its workers (medians): " + "; ".join(
        f"{name} t40 {statistics.median(cpus[name, 40]):.2f}, t400 {statistics.median(cpus[name, 400]):.2f}, "
        f"{360 / (statistics.median(cpus[name, 400]) - statistics.median(cpus[name, 40])):.1f} cells per CPU s"
        for name in checkouts))
    print(f"ratio this / base: cells/s {rates['this'] / rates['base']:.2f}x, 40-cell wall "
          f"{statistics.median(times['this', 40]) / statistics.median(times['base', 40]):.2f}x")


if __name__ == "__main__":
    main()
