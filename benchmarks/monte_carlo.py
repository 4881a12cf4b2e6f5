"""Benchmark of workers.monte_carlo against the targets of issue 3.

    python benchmarks/monte_carlo.py [--quick]

Prints one table. Rows:

* the search curves of the paper's example (3 threshold families x 100 parameters x 50
  theta values, every point's standard error within 0.2% of its cost): target <= 10 s;
* the paper's protocol (2000 trials x 1000 steps) for one law at one point, each law,
  the voi law included: target <= 1 s;
* the brute-force baseline in the same run: the paper's protocol at every (theta,
  threshold) point, timed on a reduced set of points and extrapolated to the full
  figure: target >= 100x slower than the curves;
* what compiled (numba) versions of the two hot loops would buy over the numpy ones
  the module uses (the issue takes a compiled kernel only at 5x or more).

Everything runs on one core: BLAS threads are pinned to 1 before numpy loads. The
machine's other core may be busy, so timings vary by tens of percent between runs.
"""
from __future__ import annotations

import os

for _variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from workers import monte_carlo as mc  # noqa: E402
from workers.monte_carlo import _kernels, excursions, laws, seeds, time_domain  # noqa: E402
from workers.monte_carlo.renewal import ratio_estimates  # noqa: E402
from workers.model import Plant, derive  # noqa: E402
from workers.value_iteration import solve  # noqa: E402

THRESHOLD_FAMILIES = mc.FAMILIES


def paper_model():
    return derive(Plant(
        A=[[1.3, 0], [0, -1.1]], B=[[0.1], [0.1]], C=np.eye(2),
        W=0.001 * np.eye(2), V=0.001 * np.eye(2), Q=np.eye(2), R=1,
    ))


def timed(function, *args, **kwargs):
    started = time.perf_counter()
    result = function(*args, **kwargs)
    return result, time.perf_counter() - started


# The compiled alternative, measured and not taken (below the 5x bar of the issue).
# Same algorithms as workers.monte_carlo's numpy loops, and the same rounding order, so
# the time-domain kernel reproduces the numpy result bit for bit.
try:
    import numba
except ImportError:  # pragma: no cover
    numba = None

if numba is not None:
    KINDS = {"quadratic": 0, "norm_Ae": 1, "norm_e": 2, "periodic": 3}

    @numba.njit
    def compiled_mismatch(A, weight, factor, standard, kind, parameter, period, sends, regulation):
        count, horizon, n = standard.shape
        e = np.empty(n)
        Ae = np.empty(n)
        We = np.empty(n)
        xi = np.empty(n)
        for trial in range(count):
            e[:] = 0.0
            sent = 0
            waited = 0.0
            for k in range(horizon):
                for i in range(n):
                    acc = e[0] * weight[i, 0]
                    for j in range(1, n):
                        acc += e[j] * weight[i, j]
                    We[i] = acc
                    acc = e[0] * A[i, 0]
                    for j in range(1, n):
                        acc += e[j] * A[i, j]
                    Ae[i] = acc
                    acc = standard[trial, k, 0] * factor[i, 0]
                    for j in range(1, n):
                        acc += standard[trial, k, j] * factor[i, j]
                    xi[i] = acc
                quadratic_form = e[0] * We[0]
                for j in range(1, n):
                    quadratic_form += e[j] * We[j]
                if kind == 3:
                    send = k % period == 0
                elif kind == 0:
                    send = quadratic_form >= parameter
                elif kind == 1:
                    square = Ae[0] * Ae[0]
                    for j in range(1, n):
                        square += Ae[j] * Ae[j]
                    send = math.sqrt(square) >= parameter
                else:
                    square = e[0] * e[0]
                    for j in range(1, n):
                        square += e[j] * e[j]
                    send = math.sqrt(square) >= parameter
                if send:
                    sent += 1
                    for i in range(n):
                        e[i] = xi[i]
                else:
                    waited += quadratic_form
                    for i in range(n):
                        e[i] = Ae[i] + xi[i]
            sends[trial] = sent
            regulation[trial] = waited


    @numba.njit(inline="always")
    def add_interval(differences, f, lo, hi, tau, waited):
        differences[f, 0, lo] += tau
        differences[f, 0, hi] -= tau
        differences[f, 1, lo] += tau * tau
        differences[f, 1, hi] -= tau * tau
        differences[f, 2, lo] += waited
        differences[f, 2, hi] -= waited
        differences[f, 3, lo] += waited * waited
        differences[f, 3, hi] -= waited * waited
        differences[f, 4, lo] += waited * tau
        differences[f, 4, hi] -= waited * tau


    @numba.njit
    def compiled_excursions(A, weight, factor, kinds, grids, sizes, size, max_steps, stop_cost, rng,
                          differences):
        """Accumulate excursion moments into ``differences`` (F, 6, K + 1) as difference arrays.

        Rows: tau, tau^2, R, R^2, R tau, censored. An excursion whose running maximum passes
        thresholds lo..hi-1 at step j adds (j, R) to them: +w at lo, -w at hi.
        """
        n = A.shape[0]
        families = kinds.shape[0]
        e = np.empty(n)
        Ae = np.empty(n)
        We = np.empty(n)
        z = np.empty(n)
        running = np.empty(families)
        passed = np.empty(families, dtype=np.int64)
        steps = 0
        for _ in range(size):
            for i in range(n):
                z[i] = rng.standard_normal()
            for i in range(n):
                acc = z[0] * factor[i, 0]
                for j in range(1, n):
                    acc += z[j] * factor[i, j]
                e[i] = acc
            waited = 0.0
            running[:] = -np.inf
            passed[:] = 0
            step = 1
            while True:
                steps += 1
                for i in range(n):
                    acc = e[0] * weight[i, 0]
                    for j in range(1, n):
                        acc += e[j] * weight[i, j]
                    We[i] = acc
                    acc = e[0] * A[i, 0]
                    for j in range(1, n):
                        acc += e[j] * A[i, j]
                    Ae[i] = acc
                quadratic_form = e[0] * We[0]
                square_Ae = Ae[0] * Ae[0]
                square_e = e[0] * e[0]
                for j in range(1, n):
                    quadratic_form += e[j] * We[j]
                    square_Ae += Ae[j] * Ae[j]
                    square_e += e[j] * e[j]
                finished = True
                for f in range(families):
                    kind = kinds[f]
                    if kind == 0:
                        score = quadratic_form
                    elif kind == 1:
                        score = math.sqrt(square_Ae)
                    else:
                        score = math.sqrt(square_e)
                    if score > running[f]:
                        running[f] = score
                    lo = passed[f]
                    hi = lo
                    while hi < sizes[f] and grids[f, hi] <= running[f]:
                        hi += 1
                    if hi > lo:
                        add_interval(differences, f, lo, hi, float(step), waited)
                        passed[f] = hi
                    if hi < sizes[f]:
                        finished = False
                waited += quadratic_form
                if finished:
                    break
                if step == max_steps or waited >= stop_cost:
                    for f in range(families):
                        if passed[f] < sizes[f]:
                            add_interval(differences, f, passed[f], sizes[f], float(step + 1), waited)
                            differences[f, 5, passed[f]] += 1.0
                            differences[f, 5, sizes[f]] -= 1.0
                    break
                for i in range(n):
                    z[i] = rng.standard_normal()
                for i in range(n):
                    acc = z[0] * factor[i, 0]
                    for j in range(1, n):
                        acc += z[j] * factor[i, j]
                    e[i] = Ae[i] + acc
                step += 1
        return steps


def compiled_excursions_sums(model, weight, families, grids, size, rng, factor, max_steps):
    K = max(len(g) for g in grids)
    padded = np.full((len(families), K), np.inf)
    for f, grid in enumerate(grids):
        padded[f, : len(grid)] = grid
    sizes = np.array([len(g) for g in grids], dtype=np.int64)
    kinds = np.array([KINDS[f] for f in families], dtype=np.int64)
    differences = np.zeros((len(families), 6, K + 1))
    compiled_excursions(np.ascontiguousarray(model.plant.A), np.ascontiguousarray(weight),
                        np.ascontiguousarray(factor), kinds, padded, sizes, size, max_steps, math.inf,
                        rng, differences)
    return np.cumsum(differences, axis=2)[:, :5, :K]


def best_of(repeats, function, *args):
    """The fastest of a few runs: the other core of this machine is shared."""
    times = []
    for _ in range(repeats):
        result, seconds = timed(function, *args)
        times.append(seconds)
    return result, min(times)


class Table:
    def __init__(self):
        self.rows = []

    def add(self, what, measured, target="", verdict=""):
        self.rows.append((what, measured, target, verdict))

    def print(self):
        widths = [max(len(str(row[i])) for row in self.rows + [self.header]) for i in range(4)]
        for index, row in enumerate([self.header] + self.rows):
            print("  ".join(str(cell).ljust(width) for cell, width in zip(row, widths)).rstrip())
            if index == 0:
                print("  ".join("-" * width for width in widths))

    header = ("measurement", "value", "target", "met")


def verdict(ok: bool) -> str:
    return "yes" if ok else "NO"


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a smaller brute-force sample")
    args = parser.parse_args()
    model = paper_model()
    thetas = np.linspace(0.1, 5.0, 50)
    table = Table()

    # 1. The search curves.
    result, seconds = timed(mc.curves, model, thetas, THRESHOLD_FAMILIES + ("periodic",),
                            parameters=100, seed=0)
    renewal = [result.index(f) for f in THRESHOLD_FAMILIES]
    worst_rse = float(np.max(result.se[renewal] / result.cost[renewal]))
    table.add("curves: 3 families x 100 params x 50 thetas (+ exact periodic)", f"{seconds:.2f} s",
              "<= 10 s", verdict(seconds <= 10))
    table.add("  largest se / cost over all 15000 renewal points", f"{100 * worst_rse:.3f} %",
              "<= 0.2 %", verdict(worst_rse <= 2e-3))
    table.add("  excursions, steps simulated, range rounds",
              f"{result.excursions:,}, {result.steps:,}, {result.rounds}")
    table.add("  largest censored fraction", f"{float(np.max(result.censored)):.3g}")
    curves_seconds = seconds

    # 2. The paper's protocol at one point.
    solution, solve_seconds = timed(solve, model, 1.0)
    table.add("value iteration at theta = 1 (not part of the protocol)", f"{solve_seconds:.2f} s")
    best = dict(zip(result.families, result.best_param[:, int(np.argmin(abs(thetas - 1.0)))]))
    laws = [(f, (f, float(best[f]))) for f in THRESHOLD_FAMILIES]
    laws += [("greedy", "greedy"), ("periodic", ("periodic", 3)), ("voi", solution)]
    for name, policy in laws:
        evaluation, seconds = timed(mc.evaluate, model, 1.0, policy, trials=2000, horizon=1000, seed=1)
        table.add(f"2000 x 1000 time domain, {name}", f"{seconds:.2f} s", "<= 1 s", verdict(seconds <= 1))
        if name == "voi":
            voi_evaluation = evaluation
    table.add("  voi: Monte Carlo J - value-iteration J*",
              f"{voi_evaluation.cost - solution.J:+.2e} ({(voi_evaluation.cost - solution.J) / voi_evaluation.cost_se:+.1f} se)")

    # 3. The brute-force baseline on a reduced set of points.
    sample_thetas = [0.5, 2.5] if args.quick else [0.1, 1.0, 2.5, 5.0]
    sample_k = [20, 70] if args.quick else [10, 40, 70, 95]
    brute_seconds, brute_rse = [], []
    for theta in sample_thetas:
        t = int(np.argmin(abs(thetas - theta)))
        for family in THRESHOLD_FAMILIES:
            f = result.index(family)
            for k in sample_k:
                eta = float(result.param[f, t, k])
                evaluation, seconds = timed(mc.evaluate, model, float(thetas[t]), (family, eta),
                                            trials=2000, horizon=1000, seed=2)
                brute_seconds.append(seconds)
                brute_rse.append(evaluation.cost_se / evaluation.cost)
                agreement = abs(evaluation.cost - result.cost[f, t, k]) / math.hypot(
                    evaluation.cost_se, result.se[f, t, k])
                if agreement > 4:
                    print(f"warning: {family} theta={thetas[t]:.2f} eta={eta:.4g}: "
                          f"renewal and time domain differ by {agreement:.1f} se", file=sys.stderr)
    per_point = float(np.mean(brute_seconds))
    full = per_point * 3 * 100 * 50
    table.add(f"brute force, {len(brute_seconds)} points: mean time per point",
              f"{per_point:.3f} s")
    table.add("  extrapolated to 15000 points", f"{full:,.0f} s")
    table.add("  ratio to the curves", f"{full / curves_seconds:,.0f}x", ">= 100x",
              verdict(full / curves_seconds >= 100))
    table.add("  its se / cost per point (median, largest)",
              f"{100 * np.median(brute_rse):.3f} %, {100 * max(brute_rse):.3f} %")
    # The same comparison at the brute force's precision, every renewal point as tight.
    tight = float(np.median(brute_rse))
    tight_result, tight_seconds = timed(mc.curves, model, thetas, THRESHOLD_FAMILIES + ("periodic",),
                                        parameters=100, seed=0, target_rse=tight)
    tight_rse = float(np.max(tight_result.se[renewal] / tight_result.cost[renewal]))
    table.add(f"curves with every se / cost <= {100 * tight:.3f} % (the brute force's median)",
              f"{tight_seconds:.2f} s ({100 * tight_rse:.3f} %, {tight_result.excursions:,} excursions)")
    table.add("  ratio to the brute force at that precision", f"{full / tight_seconds:,.0f}x", ">= 100x",
              verdict(full / tight_seconds >= 100))

    weight = model.M
    eta = float(best["quadratic"])

    # 4. What a compiled kernel (numba) would buy on the hot loops.
    if numba is None:
        table.add("numba alternative", "numba not installed: not measured")
    else:
        root = seeds.root(4)
        factor = _kernels.psd_sqrt(model.Xi)
        standard = time_domain.standard_noise(root, 1, range(2000), 1000, model.n)
        law = laws.resolve(("quadratic", eta), 1.0)
        arrays = [np.ascontiguousarray(a) for a in (model.plant.A, weight, factor)]
        sends, waited = np.zeros(2000, dtype=np.int64), np.zeros(2000)
        _, compile_seconds = timed(compiled_mismatch, *arrays, standard[:2], 0, eta, 1, sends[:2], waited[:2])
        (numpy_sends, numpy_waited), loop = best_of(3, time_domain.run_mismatch, model, weight, law, factor, standard)
        _, kernel = best_of(3, compiled_mismatch, *arrays, standard, 0, eta, 1, sends, waited)
        assert np.array_equal(sends, numpy_sends) and np.array_equal(waited, numpy_waited)
        table.add("time-domain loop 2000 x 1000: numpy vs numba (same bits)",
                  f"{loop:.3f} s vs {kernel:.3f} s = {loop / kernel:.1f}x", ">= 5x to take numba",
                  verdict(loop / kernel >= 5))
        table.add("  noise generation, the same for both (2000 streams)",
                  f"{best_of(3, time_domain.standard_noise, root, 1, range(2000), 1000, model.n)[1]:.3f} s")
        grids = [result.param[result.index(f), 0] for f in THRESHOLD_FAMILIES]
        size = mc.BLOCK
        compiled_excursions_sums(model, weight, THRESHOLD_FAMILIES, grids, 10, np.random.default_rng(0), factor, 10)
        (sums_numpy, _, _), vectorised = best_of(
            3, excursions.simulate_excursions, model, weight, THRESHOLD_FAMILIES, grids, size, np.random.default_rng(5), factor, 10_000)
        sums_numba, compiled = best_of(
            3, compiled_excursions_sums, model, weight, THRESHOLD_FAMILIES, grids, size,
            np.random.default_rng(6), factor, 10_000)
        table.add(f"renewal block of {size:,} excursions: numpy vs numba",
                  f"{vectorised:.3f} s vs {compiled:.3f} s = {vectorised / compiled:.1f}x", ">= 5x to take numba",
                  verdict(vectorised / compiled >= 5))
        cost_numba = ratio_estimates(sums_numba[0], size, np.array([1.0]))
        cost_numpy = ratio_estimates(sums_numpy[0], size, np.array([1.0]))
        gap = np.max(np.abs(cost_numba[0] - cost_numpy[0]) / np.hypot(cost_numba[3], cost_numpy[3]))
        table.add("  the two agree (largest gap over the quadratic curve)", f"{gap:.1f} se")

    table.print()


if __name__ == "__main__":
    main()
