"""One-off 1-D solves, timed warm: the scalar plants a = 0.9 and the random walk a = 1 (B = C =
W = V = Q = R = 1) at theta 0.5, 2 and 5, each solved ``--count`` times in one process after
five warm-up solves; ms a solve, the median of each case, and their mean.

    python benchmarks/scalar_solves.py [--tol 1e-4] [--count 60] [--rounds 3] [--against OTHER_CHECKOUT]

``--against`` runs the same in a process of that checkout (its own code on PYTHONPATH, this
interpreter), alternated with this one's, ``--rounds`` times each.
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

CASES = [(a, theta) for a in (0.9, 1.0) for theta in (0.5, 2.0, 5.0)]


def medians(tol: float, count: int) -> list[float]:
    """ms a solve, the median over ``count`` solves of each case, in this process's checkout."""
    from workers.model import Plant, derive
    from workers.problem import Problem
    from workers.value_iteration import solve

    result = []
    for a, theta in CASES:
        problem = Problem(derive(Plant(A=a, B=1.0, C=1.0, W=1.0, V=1.0, Q=1.0, R=1.0)), theta)
        for _ in range(5):
            solve(problem, tol=tol)
        seconds = []
        for _ in range(count):
            started = time.perf_counter()
            solve(problem, tol=tol)
            seconds.append(time.perf_counter() - started)
        result.append(1e3 * statistics.median(seconds))
    return result


def _in(tree: Path, tol: float, count: int) -> list[float]:
    code = (f"import sys; sys.path.insert(0, {str(Path(__file__).resolve().parent)!r}); "
            f"from scalar_solves import medians; print(*medians({tol!r}, {count!r}))")
    done = subprocess.run([sys.executable, "-c", code], cwd=tree, check=True, capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1"})
    return [float(word) for word in done.stdout.split()]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tol", type=float, default=1e-4)
    parser.add_argument("--count", type=int, default=60)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--against", type=Path, help="another checkout, timed alternated with this one")
    args = parser.parse_args()
    here = Path(__file__).resolve().parents[1]
    trees = [("this", here)] + ([("there", args.against.resolve())] if args.against else [])
    print("cases: " + ", ".join(f"a = {a:g} theta {theta:g}" for a, theta in CASES) + f"; tol {args.tol:g}")
    for _ in range(args.rounds):
        for name, tree in trees:
            ms = _in(tree, args.tol, args.count)
            row = " ".join(f"{x:5.2f}" for x in ms)
            print(f"{name:6s}{row}   mean {statistics.mean(ms):.2f} ms", flush=True)


if __name__ == "__main__":
    main()
