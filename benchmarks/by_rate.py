"""Benchmark: a sweep by rate against a sweep by theta of the same size (issue 24).

    python benchmarks/by_rate.py [--repeats 3] [--rates 8] [--trials 200] [--horizon 1000]
                                 [--systems walk,lossy,paper]

For each system, a sweep by rate of ``--rates`` target rates from 0.02 to 0.5 (log
spaced) and a sweep by theta over the prices that sweep found (the same cells, the
same region of the frontier), both with the policies voi, quadratic, norm_e and
periodic and the same Monte Carlo sizes. Each is run by the task layer in this process
(``system_task`` and ``cells_task``, one block of cells: what one worker does; no
cluster, so the figure is the numerics' own), alternating by-rate and by-theta runs
``--repeats`` times; the medians and their ratio are printed, with the solves per
target. Target: ratio <= 3.

BLAS threads are pinned to 1 before numpy loads.
"""
from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

_CHECKOUT = Path(__file__).resolve().parents[1]
if (_CHECKOUT / "storage").is_dir():
    sys.path.insert(0, str(_CHECKOUT))

from service.sweepfile import load_spec  # noqa: E402
from workers import by_rate  # noqa: E402
from workers.tasks import cells_task, system_task  # noqa: E402

SYSTEMS = {
    "walk": {"A": 1, "B": 1, "C": 1, "W": 1, "V": 1, "Q": 1, "R": 1},
    "lossy": {"A": 0.9, "B": 1, "C": 1, "W": 1, "V": 1, "Q": 1, "R": 1, "loss": 0.2},
    "paper": {"A": [[1.3, 0], [0, -1.1]], "B": [[0.1], [0.1]], "C": [[1, 0], [0, 1]],
              "W": [[0.001, 0], [0, 0.001]], "V": [[0.001, 0], [0, 0.001]], "Q": [[1, 0], [0, 1]], "R": [[1]]},
}
POLICIES = ["voi", "quadratic", "norm_e", "periodic"]


def document(label: str, axis: str, values, trials: int, horizon: int) -> dict:
    return {"name": f"bench-{label}-{axis}", "systems": [{"label": label, **SYSTEMS[label]}],
            axis: [float(v) for v in values], "closed_loop": None,
            "monte_carlo": {"policies": POLICIES, "trials": trials, "horizon": horizon, "parameters": 40,
                            "seed": 0}}


def timed(doc: dict) -> tuple[float, list]:
    spec = load_spec(doc)
    settings = spec.settings()
    started = time.perf_counter()
    system = system_task(settings, 0, spec.plants()[0])
    outcomes = cells_task(settings, system, range(len(settings.thetas)))
    seconds = time.perf_counter() - started
    errors = [o.error for o in outcomes if o.error]
    if errors:
        raise RuntimeError(errors[0])
    return seconds, [o.values for o in outcomes]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--rates", type=int, default=8)
    parser.add_argument("--trials", type=int, default=200)
    parser.add_argument("--horizon", type=int, default=1000)
    parser.add_argument("--systems", default="walk,lossy,paper")
    args = parser.parse_args()
    rates = np.geomspace(0.02, 0.5, args.rates)
    solves = []
    original = by_rate.PriceFinder.solve

    def counting(self, rate):
        before = self.solves
        found = original(self, rate)
        solves.append(self.solves - before)
        return found

    by_rate.PriceFinder.solve = counting
    print(f"{'system':<8} {'cells':>5} {'by rate s':>10} {'by theta s':>11} {'ratio':>6} {'solves/target':>14} "
          f"{'max |rate_opt - r|':>19}")
    for label in args.systems.split(","):
        by_rate_times, by_theta_times = [], []
        for _ in range(args.repeats):
            del solves[:]
            seconds, cells = timed(document(label, "rate", rates, args.trials, args.horizon))
            by_rate_times.append(seconds)
            thetas = sorted(float(cell["theta"]) for cell in cells)
            per_target = statistics.mean(solves)
            miss = max(abs(float(cell["rate_opt"]) - r) for cell, r in zip(cells, rates))
            by_theta_times.append(timed(document(label, "theta", thetas, args.trials, args.horizon))[0])
        rate_s, theta_s = statistics.median(by_rate_times), statistics.median(by_theta_times)
        print(f"{label:<8} {len(rates):>5} {rate_s:>10.2f} {theta_s:>11.2f} {rate_s / theta_s:>6.2f} "
              f"{per_target:>14.1f} {miss:>19.1e}", flush=True)


if __name__ == "__main__":
    main()
