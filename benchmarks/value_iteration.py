"""Benchmark of the value-iteration solver against the paper's own method, in one run.

    python benchmarks/value_iteration.py [--repeat 5] [--loss L ...]

For the paper's example at theta = 0.2, 1, 5 it times ``solve`` with its automatic
grid, and the paper's method (box |e_i| <= 0.2, 60 x 60 cells, nearest-cell rounding
with cell masses from the normal CDF, dense relative value iteration). Both errors are
relative to a refined solve (spacing 0.1 standard deviations of xi, box 1.5 times the
automatic one); the solver's is also given against the independent dense reference of
tests/test_dense_references.py (exact cell masses, Richardson's extrapolation of cells
of 0.2 and 0.1 sd). Then a 3-D system, against a refined 3-D solve. Times are medians
of ``--repeat`` runs on one core; ratios are taken within the same run.

With ``--four``, instead: 4-D plants (docs/model.md section 10). Isotropic plants against the
radial reference of tests/references.py (rotated or not, stable and unstable), and the
batch reactor (C = I) at theta = 0.1, with CPU seconds on one core and the tracemalloc
peak of each solve.

With ``--four --against PATH``: each 4-D solve of that table, and issue 26's isotropic plant
(A = 1.1 U, U rotating two planes by 0.3 and 1.1 rad, W = V = 1e-3 I, theta = 2), in
subprocesses of this tree and of PATH, alternated: medians of ``--repeat`` CPU and wall
seconds, their ratios, and J*'s relative difference.

With ``--against PATH`` (another checkout, e.g. /work/main), instead: the 3-D solves of
tests/systems.py three_state at theta 0.5, 1, 2, timed in subprocesses of this tree and
of PATH, alternated, medians of ``--repeat`` CPU times each.

With ``--three``, instead: rotated isotropic 3-D plants (a = 0.5, 0.9, 1.1, 1.2 at theta
0.3 to 5, and a = 0.7, 1.0 at theta 1, 2, 4) against the radial reference of
tests/references.py: the error, ``resolved``, the spacing and the CPU seconds of each
solve, medians of ``--repeat`` runs in a subprocess of this tree; with ``--against PATH``
as well, alternated with runs in PATH, both side by side.

With ``--loss``, instead: a lossy solve against a lossless one (docs/model.md section 8) on
the paper's example at theta = 0.2, 1, 5 and the 3-D system at theta = 1, per loss
given; the two alternate within each repeat, and the ratio is of their medians.
"""
from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np
import scipy.stats

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from independent import PAPER_BOXES, dense_reference, richardson  # noqa: E402
from systems import model_of  # noqa: E402

from workers.problem import Problem  # noqa: E402
from workers.value_iteration import memory_estimate, _odd_points, solve  # noqa: E402


def paper_method(model, theta, *, half_width=0.2, cells=60, tol=1e-9, max_iter=10_000):
    """The paper's method: nearest-cell rounding on a fixed box, dense transition matrix.

    Cell masses come from the normal CDF of A c + xi per axis (Xi is diagonal in the
    paper's example); mass beyond the box is rounded to the nearest edge cell.
    """
    A = model.plant.A
    std = np.sqrt(np.diag(model.Xi))
    edges = np.linspace(-half_width, half_width, cells + 1)
    centers = (edges[1:] + edges[:-1]) / 2
    bounds = edges.copy()
    bounds[0], bounds[-1] = -np.inf, np.inf
    mesh = np.stack(np.meshgrid(centers, centers, indexing="ij"), axis=-1).reshape(-1, 2)

    def cell_masses(means):
        per_axis = [np.diff(scipy.stats.norm.cdf((bounds[None, :] - means[:, i : i + 1]) / std[i]), axis=1)
                    for i in range(2)]
        return np.einsum("pi,pj->pij", *per_axis).reshape(len(means), -1)

    wait = cell_masses(mesh @ A.T)
    restart = cell_masses(np.zeros((1, 2)))[0]
    quad = np.einsum("pi,ij,pj->p", mesh, model.M, mesh)
    zero = np.argmin(np.abs(mesh).sum(axis=1))
    h = np.zeros(len(mesh))
    for iteration in range(1, max_iter + 1):
        Th = np.minimum(theta + restart @ h, quad + wait @ h)
        difference = Th - h
        h = Th - Th[zero]
        if np.ptp(difference) < tol:
            break
    return float(Th[zero]), iteration


def timed(function, repeat):
    times, result = [], None
    for _ in range(repeat):
        started = time.perf_counter()
        result = function()
        times.append(time.perf_counter() - started)
    return statistics.median(times), result


def refined(model, theta, automatic, spacing, max_memory=2**34):
    widths = 1.5 * np.asarray(automatic.half_width)
    box = 1.5 * np.asarray(automatic.box)
    points = [_odd_points(w, spacing) for w in box]
    return solve(Problem(model, theta), half_width=widths, points_per_dim=points, max_memory=max_memory)


def loss_comparison(losses, repeat):
    """Median seconds of the lossy solve and the lossless one, alternated, per case."""
    print(f"A lossy solve against a lossless one, one core; medians of {repeat} runs, alternated\n")
    header = (f"{'system':>11} {'theta':>6} {'loss':>5} | {'lossless s':>10} {'grid':>11} {'iter':>5} | "
              f"{'lossy s':>8} {'grid':>11} {'iter':>5} {'rounds':>6} | {'ratio':>6}")
    print(header)
    print("-" * len(header))
    cases = [("paper", theta) for theta in (0.2, 1.0, 5.0)] + [("three_state", 1.0)]
    for loss in losses:
        for name, theta in cases:
            model = model_of(name)
            times = {0.0: [], loss: []}
            results = {}
            for _ in range(repeat if name == "paper" else max(1, repeat // 2)):
                for each in times:
                    started = time.perf_counter()
                    results[each] = solve(Problem(model, theta, loss=each))
                    times[each].append(time.perf_counter() - started)
            lossless, lossy = (statistics.median(times[each]) for each in times)
            grids = ["x".join(str(k) for k in results[each].points_per_dim) for each in times]
            print(f"{name:>11} {theta:>6.1f} {loss:>5.2f} | {lossless:>10.3f} {grids[0]:>11} "
                  f"{results[0.0].iterations:>5} | {lossy:>8.3f} {grids[1]:>11} {results[loss].iterations:>5} "
                  f"{results[loss].box_rounds:>6} | {lossy / lossless:>5.2f}x")


FOUR_D_CASES = [(0.9, 1.0, True), (0.9, 0.2, False), (0.9, 3.0, True), (1.1, 1.0, True), (1.2, 3.0, False),
                 (1.2, 0.3, True)]


def _cpu_and_peak(function):
    import tracemalloc
    tracemalloc.start()
    started = time.process_time()
    try:
        result = function()
        return result, time.process_time() - started, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def four_states():
    """The 4-D accuracy, time and memory table."""
    import scipy.stats
    from references import batch_reactor_plant, isotropic_plant, radial_J
    from workers.model import derive

    print("4-D isotropic plants (A = a U, B = C = Q = R = I, W = V = I) against the radial reference; "
          "CPU seconds on one core\n")
    header = (f"{'a':>4} {'theta':>6} {'rotated':>7} | {'reference':>10} {'J*':>10} {'rel. error':>10} | "
              f"{'cpu s':>6} {'peak MB':>7} {'grid':>14} {'resolved':>8}")
    print(header)
    print("-" * len(header))
    for a, theta, rotated in FOUR_D_CASES:
        rotation = scipy.stats.special_ortho_group.rvs(4, random_state=3) if rotated else None
        model = derive(isotropic_plant(4, a, rotation))
        reference = radial_J(4, a, model.M[0, 0], np.sqrt(model.Xi[0, 0]), theta)
        solution, seconds, peak = _cpu_and_peak(lambda: solve(Problem(model, theta)))
        grid = "x".join(str(k) for k in solution.points_per_dim)
        print(f"{a:>4} {theta:>6} {str(rotated):>7} | {reference:>10.7f} {solution.J:>10.7f} "
              f"{(solution.J - reference) / reference:>10.1e} | {seconds:>6.1f} {peak / 2**20:>7.0f} {grid:>14} "
              f"{str(solution.resolved):>8}", flush=True)
    model = derive(batch_reactor_plant())
    solution, seconds, peak = _cpu_and_peak(lambda: solve(Problem(model, 0.1)))
    grid = "x".join(str(k) for k in solution.points_per_dim)
    print(f"\nbatch reactor (h = 0.05, C = I, W = V = 0.01 I, Q = I, R = I), theta = 0.1: J* = {solution.J:.7f}, "
          f"{seconds:.1f} s CPU, tracemalloc peak {peak / 2**20:.0f} MB, grid {grid}, "
          f"{solution.iterations} iterations, {solution.box_rounds} boxes, resolved {solution.resolved}")


_THREE_D = """
import sys, time
sys.path.insert(0, "tests")
from systems import model_of
from workers.problem import Problem
from workers.value_iteration import solve
model = model_of("three_state")
started = time.process_time()
solution = solve(Problem(model, {theta}))
print(time.process_time() - started, solution.J)
"""


def _run_in(tree: Path, code: str) -> list[str]:
    """The words ``python -c code`` prints, run in the checkout ``tree`` with its own code."""
    import subprocess

    done = subprocess.run([sys.executable, "-c", code], cwd=tree, check=True, capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(tree)})
    return done.stdout.split()


def three_states_against(other: Path, repeat: int):
    """Median CPU seconds of the 3-D solves in this tree and in ``other``, alternated."""
    here = Path(__file__).resolve().parents[1]
    print(f"3-D (three_state) solves: this tree against {other}; medians of {repeat} CPU times, alternated\n")
    for theta in (0.5, 1.0, 2.0):
        times = {here: [], other: []}
        values = {}
        for _ in range(repeat):
            for tree in times:
                seconds, J = _run_in(tree, _THREE_D.format(theta=theta))
                times[tree].append(float(seconds))
                values[tree] = float(J)
        ours, theirs = (statistics.median(times[tree]) for tree in (here, other))
        print(f"  theta {theta}: this tree {ours:.2f} s, {other.name} {theirs:.2f} s, ratio {ours / theirs:.2f}; "
              f"J* {values[here]:.9f} and {values[other]:.9f}", flush=True)


_FOUR_D = """
import sys, time
sys.path.insert(0, "tests")
import numpy as np, scipy.stats
from references import isotropic_plant
from workers.model import derive
from workers.problem import Problem
from workers.value_iteration import solve
a, theta, rotation, noise = {a!r}, {theta!r}, {rotation!r}, {noise!r}
if rotation == "random":
    U = scipy.stats.special_ortho_group.rvs(4, random_state=3)
elif rotation is None:
    U = None
else:  # the planes (e0, e1) and (e2, e3) rotated by these angles
    U = np.zeros((4, 4))
    for k, angle in enumerate(rotation):
        U[2 * k:2 * k + 2, 2 * k:2 * k + 2] = [[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]]
model = derive(isotropic_plant(4, a, U, noise=noise))
cpu, wall = time.process_time(), time.perf_counter()
solution = solve(Problem(model, theta))
print(time.process_time() - cpu, time.perf_counter() - wall, repr(solution.J),
      "x".join(str(k) for k in solution.points_per_dim), solution.iterations)
"""

# the 4-D table's cases, then issue 26's: A = 1.1 U, U rotating (e0, e1) by 0.3 rad and (e2, e3) by 1.1,
# W = V = 1e-3 I, theta = 2
FOUR_D_AGAINST = [(a, theta, "random" if rotated else None, 1.0) for a, theta, rotated in FOUR_D_CASES] + [
    (1.1, 2.0, (0.3, 1.1), 1e-3)]


def four_states_against(other: Path, repeat: int):
    """Median CPU and wall seconds of each 4-D solve in this tree and in ``other``, alternated."""
    here = Path(__file__).resolve().parents[1]
    print(f"4-D solves: this tree against {other}; medians of {repeat} runs each, alternated, "
          f"one subprocess a solve, load average {os.getloadavg()[0]:.1f} at the start\n")
    header = (f"{'a':>4} {'theta':>6} {'rotation':>10} {'W = V':>6} | {'cpu s':>6} {'base':>6} {'ratio':>5} | "
              f"{'wall s':>6} {'base':>6} {'ratio':>5} | {'grid':>11} {'iter':>4} {'J* rel. diff':>12}")
    print(header)
    print("-" * len(header))
    for a, theta, rotation, noise in FOUR_D_AGAINST:
        cpu, wall, found = {here: [], other: []}, {here: [], other: []}, {}
        for _ in range(repeat):
            for tree in (other, here):
                seconds, elapsed, J, grid, iterations = _run_in(
                    tree, _FOUR_D.format(a=a, theta=theta, rotation=rotation, noise=noise))
                cpu[tree].append(float(seconds))
                wall[tree].append(float(elapsed))
                found[tree] = (float(J), grid, iterations)
        ours, theirs = (statistics.median(cpu[tree]) for tree in (here, other))
        ours_wall, theirs_wall = (statistics.median(wall[tree]) for tree in (here, other))
        J, grid, iterations = found[here]
        label = "random" if rotation == "random" else ("none" if rotation is None else
                                                         "/".join(str(r) for r in rotation))
        print(f"{a:>4} {theta:>6} {label:>10} {noise:>6.0e} | {ours:>6.1f} {theirs:>6.1f} {ours / theirs:>5.2f} | "
              f"{ours_wall:>6.1f} {theirs_wall:>6.1f} {ours_wall / theirs_wall:>5.2f} | {grid:>11} {iterations:>4} "
              f"{(J - found[other][0]) / found[other][0]:>12.1e}", flush=True)


THREE_D_ISOTROPIC = [(a, theta) for a in (0.5, 0.9, 1.1, 1.2) for theta in (0.3, 1.0, 2.0, 3.0, 5.0)] + [
    (a, theta) for a in (0.7, 1.0) for theta in (1.0, 2.0, 4.0)]

_THREE_D_ISOTROPIC = """
import math, sys, time
sys.path.insert(0, "tests")
import scipy.stats
from references import isotropic_plant, radial_J
from workers.model import derive
from workers.problem import Problem
from workers.value_iteration import solve
for a, theta in {cases!r}:
    model = derive(isotropic_plant(3, a, scipy.stats.special_ortho_group.rvs(3, random_state=3)))
    started = time.process_time()
    solution = solve(Problem(model, theta))
    seconds = time.process_time() - started
    reference = radial_J(3, a, model.M[0, 0], math.sqrt(model.Xi[0, 0]), theta)
    print((solution.J - reference) / reference, int(solution.resolved), solution.spacing[0], seconds)
"""


def three_isotropic(other: Path | None, repeat: int):
    """The rotated isotropic 3-D plants against the radial reference, in this tree (and in
    ``other``, alternated): error, resolved, spacing and median CPU seconds."""
    here = Path(__file__).resolve().parents[1]
    trees = [here] if other is None else [other, here]
    print(f"3-D rotated isotropic plants against the radial reference; CPU seconds, medians of {repeat} runs"
          + ("" if other is None else f", alternated with {other}") + f", load average {os.getloadavg()[0]:.1f}\n")
    runs = {tree: [] for tree in trees}
    for _ in range(repeat):
        for tree in trees:
            words = [float(word) for word in _run_in(tree, _THREE_D_ISOTROPIC.format(cases=THREE_D_ISOTROPIC))]
            runs[tree].append([words[k:k + 4] for k in range(0, len(words), 4)])
    columns = f"{'error':>9} {'res.':>4} {'spacing':>7} {'cpu s':>5}"
    print(f"{'a':>4} {'theta':>5} | " + " | ".join([columns] * len(trees)) + (" | ratio" if other else ""))
    totals = {tree: 0.0 for tree in trees}
    for i, (a, theta) in enumerate(THREE_D_ISOTROPIC):
        cells, seconds = [], {}
        for tree in trees:
            error, resolved, spacing, _ = runs[tree][0][i]
            seconds[tree] = statistics.median(run[i][3] for run in runs[tree])
            totals[tree] += seconds[tree]
            cells.append(f"{error:>+9.1e} {'yes' if resolved else 'no':>4} {spacing:>7.3f} {seconds[tree]:>5.2f}")
        ratio = "" if other is None else f" | {seconds[here] / seconds[other]:.2f}"
        print(f"{a:>4} {theta:>5} | " + " | ".join(cells) + ratio, flush=True)
    print("total CPU s: " + ", ".join(f"{tree.name} {totals[tree]:.1f}" for tree in trees)
          + (f", ratio {totals[here] / totals[other]:.2f}" if other else ""))


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--loss", type=float, nargs="+", help="compare lossy solves at these losses instead")
    parser.add_argument("--four", action="store_true", help="the 4-D table instead")
    parser.add_argument("--three", action="store_true", help="the 3-D isotropic table instead")
    parser.add_argument("--against", type=Path, help="time the 3-D solves against this checkout instead")
    args = parser.parse_args()
    if args.loss:
        loss_comparison(args.loss, args.repeat)
        return
    if args.three:
        three_isotropic(args.against.resolve() if args.against else None, args.repeat)
        return
    if args.four and args.against:
        four_states_against(args.against.resolve(), args.repeat)
        return
    if args.four:
        four_states()
        return
    if args.against:
        three_states_against(args.against.resolve(), args.repeat)
        return

    paper = model_of("paper")
    print("Paper example (A = diag(1.3, -1.1)), one core; times are medians of", args.repeat, "runs\n")
    header = (f"{'theta':>6} | {'voi-sweep s':>11} {'grid':>9} {'rel. error':>10} | "
              f"{'paper s':>8} {'rel. error':>10} | {'speed-up':>8} {'accuracy gain':>13}")
    print(header)
    print("-" * len(header))
    for theta in (0.2, 1.0, 5.0):
        ours_time, ours = timed(lambda: solve(Problem(paper, theta)), args.repeat)
        reference = refined(paper, theta, ours, spacing=0.1).J
        paper_time, (paper_J, _) = timed(lambda: paper_method(paper, theta), max(1, args.repeat // 2))
        ours_error = abs(ours.J - reference) / reference
        paper_error = abs(paper_J - reference) / reference
        dense = richardson(*(dense_reference(paper, theta, PAPER_BOXES[theta], width, tol=1e-9).J
                             for width in (0.2, 0.1)))
        grid = "x".join(str(k) for k in ours.points_per_dim)
        print(f"{theta:>6.1f} | {ours_time:>11.3f} {grid:>9} {ours_error:>10.1e} | "
              f"{paper_time:>8.3f} {paper_error:>10.1e} | {paper_time / ours_time:>7.1f}x "
              f"{paper_error / max(ours_error, 1e-12):>12.0f}x")
        print(f"{'':>6}   J* = {ours.J:.6f} (refined {reference:.6f}, paper's method {paper_J:.6f}); "
              f"{abs(ours.J - dense) / dense:.1e} off the dense reference {dense:.6f}; "
              f"memory estimate {memory_estimate(ours.points_per_dim, ours._operator.out_shape, ours._operator.spacing) / 2**20:.0f} MB")

    theta = 1.0
    reference = refined(paper, theta, solve(Problem(paper, theta)), spacing=0.1).J
    print(f"\nThe paper's method refined (theta = {theta}): its cost grows as cells^4, its fixed box keeps the error")
    for cells in (30, 60, 120):
        seconds, (J, _) = timed(lambda: paper_method(paper, theta, cells=cells), 1)
        print(f"  {cells:>3} x {cells:<3} cells: {seconds:7.3f} s, rel. error {abs(J - reference) / reference:.1e}, "
              f"dense matrix {(cells ** 2) ** 2 * 8 / 2**20:,.0f} MB")

    three = model_of("three_state")
    theta = 0.5
    print("\n3-D system (tests/systems.py three_state), theta = 0.5")
    ours_time, ours = timed(lambda: solve(Problem(three, theta)), max(1, args.repeat // 2))
    reference = refined(three, theta, ours, spacing=0.3).J
    grid = "x".join(str(k) for k in ours.points_per_dim)
    memory = memory_estimate(ours.points_per_dim, ours._operator.out_shape, ours._operator.spacing)
    print(f"  solve {ours_time:.2f} s on a {grid} grid, J* = {ours.J:.6f}, refined (spacing 0.3) "
          f"{reference:.6f}, rel. error {abs(ours.J - reference) / reference:.1e}, "
          f"memory estimate {memory / 2**20:.0f} MB")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\npeak resident memory of this process (refined solves included): {peak:.0f} MB")


if __name__ == "__main__":
    main()
