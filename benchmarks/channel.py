"""Benchmark of workers.channel on the example of issue 16.

    python benchmarks/channel.py [--quick] [--trials 200] [--horizon 5000]

The example: three loops on one channel (the paper's plant, the scalar unstable plant of
tests/systems.py, the paper's plant with three times the process noise W), budgets
0.3 .. 1.5, slots 1 and 2, the three schedulers. Prints

* the budget solutions (theta*, each loop's rate, the total regulation, the fresh solves,
  the jump of the solver's rate that a mixture bridges) and their wall time;
* each scheduler's total regulation at m = 1 and 2, its gap to the bound (the budget
  solution at R = m) with its se, and the joint simulation's wall time;
* the paired difference of each scheduler from voi_index (common random numbers);
* the total time of ``channel_values`` (the issue's target: at most 20 s).

Everything is serial, on one core: BLAS threads are pinned to 1 before numpy loads. The
machine is shared, so wall times vary between runs; the CPU time is what one idle core
would take.
"""
from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.systems import paper_plant, scalar_plant  # noqa: E402
from workers.channel import SCHEDULERS, BudgetSolver, channel_values, schedules  # noqa: E402
from workers.model import Plant, derive  # noqa: E402
from workers.problem import Problem  # noqa: E402

BUDGETS = (0.3, 0.6, 0.9, 1.2, 1.5)
SLOTS = (1, 2)


def example() -> list:
    paper = paper_plant()
    noisy = Plant(A=paper.A, B=paper.B, C=paper.C, W=3 * paper.W, V=paper.V, Q=paper.Q, R=paper.R)
    return [Problem(derive(plant), 1.0) for plant in (paper, scalar_plant(), noisy)]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="40 trials of 1000 steps")
    parser.add_argument("--trials", type=int, default=200)
    parser.add_argument("--horizon", type=int, default=5000)
    arguments = parser.parse_args(argv)
    trials, horizon = (40, 1000) if arguments.quick else (arguments.trials, arguments.horizon)
    problems = example()

    started, cpu = time.perf_counter(), time.process_time()
    solver = BudgetSolver(problems)
    solved = {R: solver.solve(R) for R in sorted(set(BUDGETS) | {float(m) for m in SLOTS})}
    print(f"budget solutions ({time.perf_counter() - started:.1f} s wall, {time.process_time() - cpu:.1f} s CPU, "
          f"{solver.solves} fresh solves)")
    print("     R     theta*   rate (paper, scalar, noisy)     total       dual    solves  jump")
    for R, s in solved.items():
        rates = " ".join(f"{r:.4f}" for r in s.rates)
        print(f"{R:6.2f} {s.theta:10.5g}   {rates}   {s.total:9.5g} {s.dual:10.5g} {s.solves:6d}  {s.jump:.2g}")

    started, cpu = time.perf_counter(), time.process_time()
    bounds = {m: solved[float(m)] for m in SLOTS}
    simulated = schedules(problems, bounds, slots=SLOTS, policies=SCHEDULERS, trials=trials, horizon=horizon,
                          seed=0)
    print(f"\nschedulers: {trials} trials x {horizon} steps, jointly ({time.perf_counter() - started:.1f} s wall, "
          f"{time.process_time() - cpu:.1f} s CPU)")
    print(" m  policy          cost      se        bound     gap       gap/bound  rates")
    for s_index, m in enumerate(SLOTS):
        bound = bounds[m].dual
        for p_index, policy in enumerate(SCHEDULERS):
            cost, se = simulated.cost[s_index, p_index], simulated.cost_se[s_index, p_index]
            rates = " ".join(f"{r:.3f}" for r in simulated.rates[s_index, p_index])
            print(f"{m:2d}  {policy:14s} {cost:9.5f} {se:9.5f} {bound:9.5f} {cost - bound:9.5f} "
                  f"{100 * (cost - bound) / bound:7.1f}% +- {100 * se / bound:.1f}%  {rates}")
        for p_index, policy in enumerate(SCHEDULERS[1:], start=1):
            difference = simulated.per_trial[s_index, p_index] - simulated.per_trial[s_index, 0]
            se = difference.std(ddof=1) / math.sqrt(difference.size)
            print(f"    {policy} - voi_index = {difference.mean():.5f} +- {se:.5f} (paired)")

    started, cpu = time.perf_counter(), time.process_time()
    channel_values(problems, budgets=BUDGETS, slots=SLOTS, policies=SCHEDULERS, trials=trials, horizon=horizon,
                   seed=0, solver_options={})
    print(f"\nchannel_values, the whole example: {time.perf_counter() - started:.1f} s wall, "
          f"{time.process_time() - cpu:.1f} s CPU (target <= 20 s; serial, one core)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
