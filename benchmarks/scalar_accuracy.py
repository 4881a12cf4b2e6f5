"""The threshold law's solve of a scalar plant on a lossless link, against what is computed
another way, over many plants: the same equations on panels half as wide with twice the
nodes, the independent renewal reference (``tests/rate_reference.py``, at the solve's
threshold), the grid solver (``solve(..., method="grid")``) and, with ``--fine``, the grid
on a 0.05 sd spacing and a box 1.5 times wider. Prints the largest relative difference of
J and of the rate for each, the largest bracket, and the cases the grid took.

    python benchmarks/scalar_accuracy.py [--fine]

Plants: A = a, B = C = V = Q = R = 1 and W = 0.1, 1 or 10, a in -0.9, 0.5, 0.9, 1, 1.2, 1.5 and
2.2, at 14 thetas from 1e-6 to 1000 (those the solver takes: up to 1e5 tr(M Xi)).
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))

from rate_reference import threshold_law  # noqa: E402

from workers.model import Plant, derive  # noqa: E402
from workers.problem import Problem  # noqa: E402
from workers.value_iteration import _odd_points, largest_theta, solve, threshold  # noqa: E402

THETAS = (1e-6, 0.002, 0.01, 0.05, 0.1, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 100.0, 300.0, 1000.0)
PLANTS = [(a, W) for a in (-0.9, 0.5, 0.9, 1.0, 1.2, 1.5, 2.2) for W in (0.1, 1.0, 10.0)]


def relative(x: float, y: float) -> float:
    return abs(x - y) / abs(y)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fine", action="store_true", help="also against the grid on a 0.05 sd spacing")
    args = parser.parse_args()
    worst = {}
    grid_taken, cases, widest, ulps, outside = [], 0, 0.0, 0.0, 0

    def note(name: str, J: float, rate: float, solution) -> None:
        old = worst.get(name, (0.0, 0.0))
        worst[name] = (max(old[0], relative(solution.J, J)), max(old[1], relative(solution.rate, rate)))

    for a, W in PLANTS:
        model = derive(Plant(A=a, B=1.0, C=1.0, W=W, V=1.0, Q=1.0, R=1.0))
        for theta in THETAS:
            problem = Problem(model, theta)
            if theta > largest_theta(problem):
                continue
            cases += 1
            solution = solve(problem)
            if solution.method != threshold.METHOD:
                grid_taken.append(f"a = {a:g}, W = {W:g}, theta {theta:g} (rate {solution.rate:.1e})")
                continue
            widest = max(widest, (solution.J_high - solution.J_low) / solution.J)
            M, std = float(problem.weight[0, 0]), math.sqrt(float(model.Xi[0, 0]))
            k = math.sqrt(solution.eta_low / M)
            rate, regulation = threshold_law(a, M, std, k)
            note("reference", theta * rate + regulation, rate, solution)
            finer = threshold._Renewal(a, M * std**2, theta, [k / std], orders=[2 * threshold.ORDER],
                                       panel=threshold.PANEL / 2)
            note("finer rule", float(finer.J[0]), float(finer.rate[0]), solution)
            ulps = max(ulps, abs(solution.J - float(finer.J[0])) / (sys.float_info.epsilon * solution.J))
            outside += not solution.J_low <= float(finer.J[0]) <= solution.J_high
            grid = solve(problem, method="grid")
            note("grid, automatic", grid.J, grid.rate, solution)
            if args.fine:
                box = 1.5 * solution.box[0]
                fine = solve(problem, half_width=1.5 * solution.half_width[0], points_per_dim=_odd_points(box, 0.05))
                note("grid, 0.05 sd", fine.J, fine.rate, solution)
    print(f"{cases} cases, {cases - len(grid_taken)} by the threshold law; largest relative difference:")
    print(f"{'against':<18} {'J':>9} {'rate':>9}")
    for name, (J, rate) in worst.items():
        print(f"{name:<18} {J:9.1e} {rate:9.1e}")
    print(f"widest bracket (J_high - J_low) / J: {widest:.1e}; J off the finer rule's by {ulps:.0f} ulps at most, "
          f"which is outside the bracket in {outside} cases")
    print("left to the grid:", "; ".join(grid_taken) or "none")


if __name__ == "__main__":
    main()
