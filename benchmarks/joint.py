"""Benchmark of workers.joint: two loops on one slot, solved exactly (docs/model.md section 12).

    python benchmarks/joint.py [--trials 200] [--horizon 5000] [--skip-example] [--four]

Prints, for each pair of loops (two scalar pairs, and the example: the paper's plant with
the scalar a = 1.2 of tests/systems.py, 3 joint states):

* J_joint at theta = 0 (one free slot, used every step), its bracket, the grid, the box,
  the rates and the solve's wall and CPU time;
* the Lagrangian bound at R = 1 (``channel.BudgetSolver``), and J_joint's gap above it;
* each channel scheduler's simulated regulation at m = 1, its paired gap to the joint law
  simulated on the same noise (common random numbers), and its gap to the bound;
* round robin's exact regulation (``joint.round_robin_regulation``);
* the stationary share of steps where voi_index's choice departs from the joint law.

``--four`` solves two of the paper's plants (4 joint states) as well, the solve alone.

Serial, on one core: BLAS threads are pinned to 1 before numpy loads.
"""
from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.systems import paper_plant, scalar_plant  # noqa: E402
from workers.channel import SCHEDULERS, BudgetSolver, extended_voi, schedules  # noqa: E402
from workers.joint import paired, round_robin_regulation, simulate_joint, solve_joint  # noqa: E402
from workers.model import Plant, derive  # noqa: E402
from workers.problem import Problem  # noqa: E402


def pairs() -> dict:
    unstable = derive(scalar_plant())
    stable = derive(Plant(A=0.9, B=1.0, C=1.0, W=0.02, V=0.01, Q=1.0, R=1.0))
    return {
        "scalar 1.2 + scalar 0.9": [Problem(unstable, 1.0), Problem(stable, 1.0)],
        "scalar 1.2 + scalar 0.9, loss 0.2 on loop 2": [Problem(unstable, 1.0), Problem(stable, 1.0, loss=0.2)],
        "example: paper + scalar 1.2": [Problem(derive(paper_plant()), 1.0), Problem(unstable, 1.0)],
    }


def departure(joint, bound, problems, runs_states) -> float:
    """The share of the joint law's visited states where voi_index picks the other loop."""
    e1, e2 = runs_states
    law = joint.policy(e1, e2)
    voi = np.stack([extended_voi(s, e) for s, e in zip(bound.solutions, (e1, e2))])
    index = np.where(voi[0] >= voi[1], 1, 2)
    return float(np.mean(law != index))


def visited(joint, problems, steps=20_000, seed=5):
    """States of one long run of the joint law (for ``departure``)."""
    rng = np.random.default_rng(seed)
    e = [np.zeros(p.n) for p in problems]
    out = [[], []]
    factors = [np.linalg.cholesky(p.model.Xi + 1e-300 * np.eye(p.n)) for p in problems]
    for _ in range(steps):
        a = int(joint.policy(e[0][None], e[1][None])[0])
        for i, p in enumerate(problems):
            out[i].append(e[i].copy())
            xi = factors[i] @ rng.standard_normal(p.n)
            delivered = a == i + 1 and rng.random() >= p.loss
            e[i] = xi if delivered else p.model.plant.A @ e[i] + xi
    return np.array(out[0]), np.array(out[1])


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--trials", type=int, default=200)
    parser.add_argument("--horizon", type=int, default=5000)
    parser.add_argument("--skip-example", action="store_true")
    parser.add_argument("--four", action="store_true", help="two of the paper's plants too (4 joint states)")
    args = parser.parse_args()
    for name, problems in pairs().items():
        if args.skip_example and name.startswith("example"):
            continue
        print(f"== {name}")
        wall, cpu = time.perf_counter(), time.process_time()
        joint = solve_joint(problems, 0.0)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        print(f"J_joint {joint.J:.7g}  bracket [{joint.J_low:.9g}, {joint.J_high:.9g}]  grid "
              f"{' x '.join(map(str, joint.points_per_dim))}  box {joint.box[0]:.3g} sd  edge mass "
              f"{joint.edge_mass:.1e}  rates {joint.rates.round(4).tolist()}  solve {wall:.1f} s wall, "
              f"{cpu:.1f} s CPU")
        bound = BudgetSolver(problems).solve(1.0)
        print(f"bound {bound.dual:.7g}  J_joint / bound - 1 = {joint.J / bound.dual - 1:+.1%}")
        started = time.perf_counter()
        simulated = schedules(problems, {1: bound}, slots=[1], policies=SCHEDULERS, trials=args.trials,
                              horizon=args.horizon, seed=0)
        runs = simulate_joint(joint, problems, trials=args.trials, horizon=args.horizon, seed=0)
        print(f"simulated ({args.trials} x {args.horizon}) in {time.perf_counter() - started:.1f} s; joint law "
              f"{runs.cost:.7g} +- {runs.cost_se:.2g} (J_joint {joint.J:.7g})")
        for index, policy in enumerate(SCHEDULERS):
            gap, se = paired(simulated.per_trial[0, index], runs.per_trial)
            cost = simulated.cost[0, index]
            print(f"  {policy:14s} {cost:.7g} +- {simulated.cost_se[0, index]:.2g}   over the joint law "
                  f"{gap:+.4g} +- {se:.2g} ({gap / joint.J:+.2%})   over the bound {cost / bound.dual - 1:+.1%}")
        print(f"  round_robin exact {round_robin_regulation(problems):.7g}")
        print(f"  voi_index departs from the joint law on {departure(joint, bound, problems, visited(joint, problems)):.1%}"
              f" of the joint law's visited states")
    if args.four:
        print("== two of the paper's plants (4 joint states), the solve alone")
        paper = Problem(derive(paper_plant()), 1.0)
        wall, cpu = time.perf_counter(), time.process_time()
        joint = solve_joint([paper, paper], 0.0)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        print(f"J_joint {joint.J:.7g}  grid {' x '.join(map(str, joint.points_per_dim))}  box {joint.box[0]:.3g} sd  "
              f"edge mass {joint.edge_mass:.1e}  solve {wall:.1f} s wall, {cpu:.1f} s CPU")


if __name__ == "__main__":
    main()
