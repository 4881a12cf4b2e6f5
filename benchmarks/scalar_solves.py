"""One-off 1-D solves, timed warm: the scalar plants a = 0.9 and the random walk a = 1 (B = C =
W = V = Q = R = 1) at theta 0.5, 2 and 5, each solved ``--count`` times in one process after
five warm-up solves; ms a solve, the median of each case, and their mean.

    python benchmarks/scalar_solves.py [--tol 1e-4] [--count 60] [--rounds 3] [--against OTHER_CHECKOUT] [--parts]

``--against`` runs the same in a process of that checkout (its own code on PYTHONPATH, this
interpreter), alternated with this one's, ``--rounds`` times each. ``--parts`` times instead
where one solve of a = 0.9 at theta 2 goes: each of the solver's parts (``PARTS``, those the
checkout has) wrapped with a timer where the solver calls it, ms a solve over ``--count``
solves, the timers included (a part's figure includes the parts it calls). These are the
grid's parts: where the checkout has ``solve(method=...)`` it is asked for the grid.
"""
from __future__ import annotations

import argparse
import collections
import inspect
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

CASES = [(a, theta) for a in (0.9, 1.0) for theta in (0.5, 2.0, 5.0)]
# the parts of a solve, as ``workers.value_iteration.solver`` names them (and the operator's stationary pass)
PARTS = ("_Coordinates", "_initial_half_width", "_affordable_spacing", "_Operator", "_iterate", "_Crossings",
         "_kink_on", "_boundary_points", "_attempt_rate", "_display_grid")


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


def parts(tol: float, count: int) -> list[float]:
    """ms a solve of a = 0.9 at theta 2: the whole, then each of ``PARTS`` and the stationary
    pass (NaN for a part the checkout does not have)."""
    from workers.model import Plant, derive
    from workers.problem import Problem
    from workers.value_iteration import bellman, solver

    spent = collections.defaultdict(float)

    def timed(name, inner):
        def part(*args, **kwargs):
            started = time.perf_counter()
            try:
                return inner(*args, **kwargs)
            finally:
                spent[name] += time.perf_counter() - started
        return part

    missing = {name for name in PARTS if not hasattr(solver, name)}
    for name in set(PARTS) - missing:
        setattr(solver, name, timed(name, getattr(solver, name)))
    bellman._Operator.stationary_out_mass = timed("stationary", bellman._Operator.stationary_out_mass)
    problem = Problem(derive(Plant(A=0.9, B=1.0, C=1.0, W=1.0, V=1.0, Q=1.0, R=1.0)), 2.0)
    grid = {"method": "grid"} if "method" in inspect.signature(solver.solve).parameters else {}
    for _ in range(5):
        solver.solve(problem, tol=tol, **grid)
    spent.clear()
    started = time.perf_counter()
    for _ in range(count):
        solver.solve(problem, tol=tol, **grid)
    spent["whole"] = time.perf_counter() - started
    names = ("whole",) + PARTS + ("stationary",)
    return [float("nan") if name in missing else 1e3 * spent[name] / count for name in names]


def _in(tree: Path, tol: float, count: int, measure: str = "medians") -> list[float]:
    code = (f"import sys; sys.path.insert(0, {str(Path(__file__).resolve().parent)!r}); "
            f"from scalar_solves import {measure}; print(*{measure}({tol!r}, {count!r}))")
    done = subprocess.run([sys.executable, "-c", code], cwd=tree, check=True, capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1"})
    return [float(word) for word in done.stdout.split()]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tol", type=float, default=1e-4)
    parser.add_argument("--count", type=int, default=60)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--against", type=Path, help="another checkout, timed alternated with this one")
    parser.add_argument("--parts", action="store_true", help="where a solve of a = 0.9 at theta 2 goes")
    args = parser.parse_args()
    here = Path(__file__).resolve().parents[1]
    trees = [("this", here)] + ([("there", args.against.resolve())] if args.against else [])
    if args.parts:
        names = ("whole",) + PARTS + ("stationary",)
        print(f"a = 0.9 theta 2, tol {args.tol:g}: ms a solve by part, where the solver calls it, timers included")
        for _ in range(args.rounds):
            for name, tree in trees:
                ms = _in(tree, args.tol, args.count, "parts")
                print(f"{name:6s}" + "  ".join(f"{part.strip('_')} {x:.3f}" for part, x in zip(names, ms)), flush=True)
        return
    print("cases: " + ", ".join(f"a = {a:g} theta {theta:g}" for a, theta in CASES) + f"; tol {args.tol:g}")
    for _ in range(args.rounds):
        for name, tree in trees:
            ms = _in(tree, args.tol, args.count)
            row = " ".join(f"{x:5.2f}" for x in ms)
            print(f"{name:6s}{row}   mean {statistics.mean(ms):.2f} ms", flush=True)


if __name__ == "__main__":
    main()
