"""What the exact rate costs a solve: this tree against a baseline checkout, in one run.

    python benchmarks/rate_cost.py --against /work/base [--repeat 3] [--python PATH] [--only LABEL]

Each case is one ``solve`` (automatic grid) in a fresh subprocess of this tree and of the
baseline, alternated within each repeat; the CPU seconds of the solve alone (not the
imports) are taken, and the table gives their medians, the ratio of the medians, and
both trees' rates. The baseline runs under its own interpreter (``--python``, by
default its .venv's).
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
from pathlib import Path

CASES = [
    ("random walk, theta 100", "scalar1", 100.0, 0.0),
    ("paper, theta 0.2", "paper", 0.2, 0.0),
    ("paper, theta 1", "paper", 1.0, 0.0),
    ("paper, theta 5", "paper", 5.0, 0.0),
    ("paper, theta 1, loss 0.3", "paper", 1.0, 0.3),
    ("coupled, theta 0.5", "coupled", 0.5, 0.0),
    ("three_state, theta 1", "three_state", 1.0, 0.0),
    ("isotropic 2-D, theta 1", "isotropic2", 1.0, 0.0),
    ("isotropic 3-D, theta 1", "isotropic3", 1.0, 0.0),
    ("isotropic 4-D, theta 1", "isotropic4", 1.0, 0.0),
]

_ONE = """
import os, sys, time
os.environ["OMP_NUM_THREADS"] = os.environ["OPENBLAS_NUM_THREADS"] = "1"
sys.path.insert(0, "tests")
from references import isotropic_plant
from systems import model_of
from workers.model import Plant, derive
from workers.problem import Problem
from workers.value_iteration import solve
name = {name!r}
if name == "scalar1":
    model = derive(Plant(A=1.0, B=1.0, C=1.0, W=1.0, V=1.0, Q=1.0, R=1.0))
elif name.startswith("isotropic"):  # a = 0.9: a round no-send region
    model = derive(isotropic_plant(int(name[-1]), 0.9))
else:
    model = model_of(name)
started = time.process_time()
solution = solve(Problem(model, {theta!r}, loss={loss!r}))
print(time.process_time() - started, solution.rate)
"""


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--against", type=Path, required=True)
    parser.add_argument("--python", type=Path, help="the baseline's interpreter (default: its .venv)")
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--only", default="", help="the cases whose label contains this")
    args = parser.parse_args()
    here = Path(__file__).resolve().parents[1]
    other = args.against.resolve()
    pythons = {here: sys.executable, other: str(args.python or other / ".venv" / "bin" / "python")}
    print(f"One solve, this tree against {other}; medians of {args.repeat} CPU times, alternated\n")
    print(f"{'case':<28} {'this s':>8} {'base s':>8} {'ratio':>6}   {'rate (this)':>12} {'rate (base)':>12}")
    ratios = []
    for label, name, theta, loss in (case for case in CASES if args.only in case[0]):
        times = {here: [], other: []}
        rates = {}
        for _ in range(args.repeat):
            for tree in (here, other):
                done = subprocess.run([pythons[tree], "-c", _ONE.format(name=name, theta=theta, loss=loss)],
                                      cwd=tree, check=True, capture_output=True, text=True,
                                      env={**os.environ, "PYTHONPATH": str(tree)})
                seconds, rate = done.stdout.split()
                times[tree].append(float(seconds))
                rates[tree] = float(rate)
        ours, theirs = (statistics.median(times[tree]) for tree in (here, other))
        ratios.append(ours / theirs)
        print(f"{label:<28} {ours:8.3f} {theirs:8.3f} {ours / theirs:6.2f}   {rates[here]:12.7f} {rates[other]:12.7f}",
              flush=True)
    print(f"\nratio of medians: {min(ratios):.2f} to {max(ratios):.2f}")


if __name__ == "__main__":
    main()
