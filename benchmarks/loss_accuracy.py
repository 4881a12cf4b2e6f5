"""The accuracy of J* with losses (docs/model.md section 8): loss x theta x dimension, in one run.

    python benchmarks/loss_accuracy.py [--dims 1 2 3] [--trials 200] [--horizon 2000]

1-D: scalar plants (a = 0.9, 1.2, 1.5) against the dense reference of tests/independent.py
(``dense_lossy_scalar``, Richardson's extrapolation of cells of 0.05 and 0.025 sd; a = 1.5
at loss 0.3 is left out: its stationary e^2 has an infinite variance). 2-D (the paper's
and the coupled plant) and 3-D (three_state): against the same solver on a grid twice
as fine (``finer``) and on a box 1.5 times as wide (``larger``), and against a time-domain
simulation of the computed law on the lossy link (tests/independent.py ``simulate``:
``sim - J`` in its standard errors). The target is 1e-4 (relative) against every
reference and 3 standard errors against the simulation.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from independent import dense_lossy_scalar, richardson, simulate  # noqa: E402
from references import refined_J  # noqa: E402
from systems import model_of  # noqa: E402

from workers.model import Plant, derive  # noqa: E402
from workers.problem import Problem  # noqa: E402
from workers.value_iteration import solve  # noqa: E402

LOSSES = (0.1, 0.3)
SCALAR = {0.9: 15, 1.2: 45, 1.5: 30}  # a: the dense reference's half-width, in noise sd
SCALAR_THETAS = (0.5, 2.0)
SYSTEMS = {2: {"paper": (0.2, 1.0, 5.0), "coupled": (0.1, 0.3, 1.0)}, 3: {"three_state": (0.3, 1.0, 3.0)}}
REFERENCE_WIDTHS = (0.05, 0.025)  # the dense reference's cells, in noise sd


def scalar_rows():
    for a, box in SCALAR.items():
        model = derive(Plant(A=a, B=1.0, C=1.0, W=0.01, V=0.01, Q=1.0, R=1.0))
        std, weight = math.sqrt(model.Xi[0, 0]), model.M[0, 0]
        for loss in LOSSES:
            if a == 1.5 and loss == 0.3:
                continue
            for theta in SCALAR_THETAS:
                started = time.perf_counter()
                solution = solve(Problem(model, theta, loss=loss))
                seconds = time.perf_counter() - started
                dense = richardson(*(dense_lossy_scalar(a, weight, std, theta, loss, half_width_sd=box,
                                                        width_sd=width) for width in REFERENCE_WIDTHS))
                yield (1, f"a={a}", loss, theta, solution, seconds,
                       f"dense {abs(solution.J / dense - 1):.1e}", "", "")


def system_rows(d, trials, horizon):
    for name, thetas in SYSTEMS[d].items():
        model = model_of(name)
        for loss in LOSSES:
            for theta in thetas:
                started = time.perf_counter()
                solution = solve(Problem(model, theta, loss=loss))
                seconds = time.perf_counter() - started
                finer = refined_J(model, theta, solution, spacing=0.5, loss=loss)
                larger = refined_J(model, theta, solution, box=1.5, loss=loss)
                simulated = simulate(model, theta, solution.policy, trials=trials, horizon=horizon, seed=15,
                                     burn_in=100, loss=loss)
                cost, se = simulated.mean_and_se(simulated.cost)
                yield (d, name, loss, theta, solution, seconds,
                       f"finer {abs(finer / solution.J - 1):.1e}", f"larger {abs(larger / solution.J - 1):.1e}",
                       f"{cost:.5f} +- {se:.1e} ({(cost - solution.J) / se:+.1f} se)")


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dims", type=int, nargs="+", default=[1, 2, 3], choices=[1, 2, 3])
    parser.add_argument("--trials", type=int, default=200)
    parser.add_argument("--horizon", type=int, default=2000)
    args = parser.parse_args()
    print(f"J* with losses against its references; relative differences; the simulations are "
          f"{args.trials} trials of {args.horizon} steps\n")
    header = (f"{'d':>1} {'system':>11} {'loss':>4} {'theta':>5} | {'J*':>9} {'grid':>11} {'s':>6} | "
              f"{'reference':>15} {'':>15} | {'simulated':>28}")
    print(header)
    print("-" * len(header))
    for d in args.dims:
        rows = scalar_rows() if d == 1 else system_rows(d, args.trials, args.horizon)
        for d_, name, loss, theta, solution, seconds, first, second, simulated in rows:
            grid = "x".join(str(k) for k in solution.points_per_dim)
            print(f"{d_:>1} {name:>11} {loss:>4.1f} {theta:>5.1f} | {solution.J:>9.6f} {grid:>11} "
                  f"{seconds:>6.2f} | {first:>15} {second:>15} | {simulated:>28}", flush=True)


if __name__ == "__main__":
    main()
