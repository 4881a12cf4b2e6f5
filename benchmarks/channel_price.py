"""The channel's price theta*(R) on exact rates: this tree against a baseline checkout.

    python benchmarks/channel_price.py --against /work/base [--python PATH] [--check]

The loops of benchmarks/channel.py (the paper's plant, the scalar unstable plant of
tests/systems.py, the paper's plant with three times W), budgets R = 0.5 and 1.0. For
each tree (a subprocess, the baseline under its own interpreter) it prints theta*, each
loop's rate, the total regulation, the jump the root finder bridged and the CPU seconds.
With ``--check``, for this tree: the envelope theorem at its theta*, sum_i dJ_i*/dtheta
by central differences (theta +- 1%) on each loop's box at half its spacing, against R;
and the theta at which those refined rates sum to R, by one secant step from theta*.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

_ONE = """
import os, sys, time, json
os.environ["OMP_NUM_THREADS"] = os.environ["OPENBLAS_NUM_THREADS"] = "1"
sys.path.insert(0, "tests")
from systems import paper_plant, scalar_plant
from workers.channel import BudgetSolver
from workers.model import Plant, derive
from workers.problem import Problem
paper = paper_plant()
noisy = Plant(A=paper.A, B=paper.B, C=paper.C, W=3 * paper.W, V=paper.V, Q=paper.Q, R=paper.R)
problems = [Problem(derive(plant), 1.0) for plant in (paper, scalar_plant(), noisy)]
solver = BudgetSolver(problems)
out = []
for budget in (0.5, 1.0):
    started = time.process_time()
    solution = solver.solve(budget)
    out.append(dict(budget=budget, theta=solution.theta, rates=[float(r) for r in solution.rates],
                    total=solution.total, jump=solution.jump, solves=solution.solves,
                    seconds=time.process_time() - started))
print(json.dumps(out))
"""

_CHECK = """
import sys, json
import numpy as np
sys.path.insert(0, "tests")
from systems import paper_plant, scalar_plant
from workers.model import Plant, derive
from workers.problem import Problem
from workers.value_iteration import solve, _Coordinates, _odd_points, _Truncation
paper = paper_plant()
noisy = Plant(A=paper.A, B=paper.B, C=paper.C, W=3 * paper.W, V=paper.V, Q=paper.Q, R=paper.R)
models = [derive(plant) for plant in (paper, scalar_plant(), noisy)]

def refined_rate(model, theta):
    solution = solve(Problem(model, theta))
    widths = np.asarray(solution.box)
    shape = tuple(_odd_points(w, s * 0.5) for w, s in zip(widths, solution.spacing))
    J = [_Truncation(_Coordinates(model, "one-step", 0.0), theta * (1 + d), widths, shape, 1e-11, 10000,
                     2**33).J for d in (0.01, -0.01)]
    return (J[0] - J[1]) / (0.02 * theta)

for budget, theta in json.loads(sys.argv[1]):
    rates = [sum(refined_rate(m, t) for m in models) for t in (theta, theta * 1.01)]
    slope = (rates[1] - rates[0]) / (0.01 * theta)
    print(f"  R {budget}: at theta* {theta:.6f} the refined rates sum to {rates[0]:.7f} "
          f"({(rates[0] - budget) / budget:+.2e}); they meet R at {theta + (budget - rates[0]) / slope:.6f} "
          f"({(budget - rates[0]) / slope / theta:+.2e} of theta*)", flush=True)
"""


def main():
    import json

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--against", type=Path, required=True)
    parser.add_argument("--python", type=Path)
    parser.add_argument("--check", action="store_true")
    args = parser.parse_args()
    here = Path(__file__).resolve().parents[1]
    other = args.against.resolve()
    pythons = {here: sys.executable, other: str(args.python or other / ".venv" / "bin" / "python")}
    found = {}
    for tree in (here, other):
        done = subprocess.run([pythons[tree], "-c", _ONE], cwd=tree, check=True, capture_output=True, text=True,
                              env={**os.environ, "PYTHONPATH": str(tree)})
        found[tree] = json.loads(done.stdout)
        print(f"{tree}:")
        for row in found[tree]:
            rates = ", ".join(f"{r:.6f}" for r in row["rates"])
            print(f"  R {row['budget']}: theta* {row['theta']:.6f}, rates {rates}, total regulation "
                  f"{row['total']:.7g}, jump {row['jump']:.2g}, {row['solves']} solves, {row['seconds']:.2f} s CPU")
    if args.check:
        print("the envelope theorem at this tree's theta* (refined grids):")
        pairs = json.dumps([[row["budget"], row["theta"]] for row in found[here]])
        subprocess.run([sys.executable, "-c", _CHECK, pairs], cwd=here, check=True,
                       env={**os.environ, "PYTHONPATH": str(here)})


if __name__ == "__main__":
    main()
