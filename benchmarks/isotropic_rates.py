"""The optimal law's rate on the isotropic plants against the exact radial reference.

    python benchmarks/isotropic_rates.py [--against OTHER] [--slow]

Each case is one ``solve`` (automatic grid) of the isotropic plant A = a I, B = C = Q = R =
W = V = I (tests/references.py), whose no-send region is a ball a few nodes across, against
the best radial threshold law's rate (tests/rate_reference.py: its renewal equations in |e|,
minimised over the threshold). ``--against``: the same solves in another checkout (in a
subprocess with its own code), beside this tree's. ``--slow`` adds the 4-D cases (35^4 and
37^4 nodes, a few seconds each).
"""
from __future__ import annotations

import argparse
import math
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(HERE), str(HERE / "tests")]

CASES = [(2, 0.9, 1.0), (2, 0.9, 0.2), (2, 0.9, 3.0), (2, 1.1, 1.0), (3, 0.9, 1.0), (3, 0.9, 3.0), (3, 1.1, 1.0)]
SLOW = [(4, 0.9, 1.0), (4, 1.1, 1.0)]

_ONE = """
import sys
sys.path.insert(0, "tests")
from references import isotropic_plant
from workers.model import derive
from workers.problem import Problem
from workers.value_iteration import solve
solution = solve(Problem(derive(isotropic_plant({n}, {a})), {theta}))
print(solution.rate, solution.points_per_dim[0])
"""


def rate_in(tree: Path, n: int, a: float, theta: float) -> tuple:
    done = subprocess.run([sys.executable, "-c", _ONE.format(n=n, a=a, theta=theta)], cwd=tree, check=True,
                          capture_output=True, text=True, env={"PYTHONPATH": str(tree), "PATH": ""})
    rate, points = done.stdout.split()
    return float(rate), int(points)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--against", type=Path, help="another checkout, solved beside this one")
    parser.add_argument("--slow", action="store_true", help="the 4-D cases too")
    args = parser.parse_args()
    from rate_reference import optimal_threshold
    from references import isotropic_plant
    from workers.model import derive

    print(f"{'n':>2} {'a':>4} {'theta':>5} {'grid':>5} {'reference':>10} {'this':>9}"
          + (f" {'other':>9}" if args.against else ""))
    for n, a, theta in CASES + (SLOW if args.slow else []):
        model = derive(isotropic_plant(n, a))
        weight, std = float(model.M[0, 0]), math.sqrt(float(model.Xi[0, 0]))
        _, reference, _, _ = optimal_threshold(a, weight, std, theta, n=n, tol=1e-10)
        ours, points = rate_in(HERE, n, a, theta)
        line = f"{n:>2} {a:>4} {theta:>5} {points:>4}^{n} {reference:10.7f} {ours / reference - 1:+9.1e}"
        if args.against:
            line += f" {rate_in(args.against.resolve(), n, a, theta)[0] / reference - 1:+9.1e}"
        print(line, flush=True)


if __name__ == "__main__":
    main()
