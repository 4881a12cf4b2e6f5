"""A hand-made grid against ``solve``, paired in one run (issue 29, the peer comparison).

    python benchmarks/peer.py [--repeat 5] [--nodes 401] [--block 40]

The peer is what a user would write by hand: the scalar plant's e discretized on
``--nodes`` uniform nodes of [-L, L] (L = 6 standard deviations of e's spread without
sending, sqrt(Xi / (1 - a^2))), each node's successor spread over the nodes by Gaussian
cell masses (the edge cells take the tails), and the average-cost problem
h + J = min(theta + E h(xi), e'We + E h(ae + xi)) solved by a dense relative value
iteration in numpy, and by pymdptoolbox's ``RelativeValueIteration`` when it is
installed (``pip install -e .[benchmark]``; its rewards are the costs negated). Each
peer runs at span tolerances 1e-3 .. 1e-9; ``solve`` at ``tol`` 1e-4, 1e-6 and its
default. Errors are relative to a refined ``solve`` (spacing 0.05 sd of xi, the box
1.5 times the automatic one). "to 1e-4" is the fastest run of a method whose error is
within 1e-4, "to 1e-6" within 1e-6 ("-" when none is). Times are medians of
``--repeat`` runs, the methods alternated within each repeat.

Plants: a = 0.9 (B = C = W = V = Q = R = 1, as the tiny sweep) and the random walk
a = 1, at theta 0.5, 2, 5. In 2-D (the paper's plant) the dense peer is
benchmarks/value_iteration.py's paper method (60 x 60 cells: a 3600 x 3600 matrix);
at theta = 1 only, as its cost grows as cells^4.

``--block N`` then times a sweep's block on the scalar plant a = 0.9: N thetas in 0.1-10
solved in order, as ``workers.tasks.cells_task`` runs them (sharing a
``workers.value_iteration.Reuse`` where the checkout has one), at each ``tol``: ms per
solve (of CPU: the wall of a shared machine varies more) and the largest relative
difference from the default's J, against the same thetas solved one by one, alternated.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import scipy.stats  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))
sys.path.insert(0, str(HERE))
from systems import model_of  # noqa: E402

from workers.model import Plant, derive  # noqa: E402
from workers.problem import Problem  # noqa: E402
from workers.value_iteration import _odd_points, solve  # noqa: E402

try:
    from workers.value_iteration import Reuse  # noqa: E402
except ImportError:  # a checkout before it: every solve on its own
    Reuse = None

TOLERANCES = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9)


def hand_grid(model, nodes: int):
    """The peer's MDP: nodes, the wait and restart transition matrices, the waiting cost."""
    a, xi = float(model.plant.A[0, 0]), float(model.Xi[0, 0])
    spread = np.sqrt(xi / max(1 - a * a, 0.05))  # the random walk: as a = 0.975
    e = np.linspace(-6 * spread, 6 * spread, nodes)
    edges = np.concatenate([[-np.inf], (e[1:] + e[:-1]) / 2, [np.inf]])
    std = np.sqrt(xi)
    wait = np.diff(scipy.stats.norm.cdf((edges[None, :] - a * e[:, None]) / std), axis=1)
    restart = np.diff(scipy.stats.norm.cdf(edges / std))
    cost = float(model.M[0, 0]) * e * e
    return e, wait, restart, cost


def dense_rvi(grid, theta: float, tol: float, max_iter: int = 100_000) -> float:
    """J of the hand grid by relative value iteration, until the span of Th - h < tol."""
    e, wait, restart, cost = grid
    zero = int(np.argmin(np.abs(e)))
    h = np.zeros(e.size)
    for _ in range(max_iter):
        Th = np.minimum(theta + restart @ h, cost + wait @ h)
        difference = Th - h
        h = Th - Th[zero]
        if np.ptp(difference) < tol:
            break
    return float(np.mean([difference.max(), difference.min()]))


def toolbox_rvi(grid, theta: float, tol: float) -> float:
    import mdptoolbox.mdp

    e, wait, restart, cost = grid
    transitions = np.stack([np.broadcast_to(restart, wait.shape), wait])
    rewards = -np.stack([np.full(e.size, theta), cost], axis=1)
    solver = mdptoolbox.mdp.RelativeValueIteration(transitions, rewards, epsilon=tol, max_iter=100_000)
    solver.run()
    return -float(solver.average_reward)


def reference_J(model, theta: float) -> float:
    automatic = solve(Problem(model, theta))
    box = 1.5 * np.asarray(automatic.box)
    return solve(Problem(model, theta), half_width=1.5 * np.asarray(automatic.half_width),
                 points_per_dim=[_odd_points(w, 0.05) for w in box]).J


def fastest_within(runs, bound):
    """The least median time of the runs whose error is within ``bound``, or None."""
    times = [seconds for seconds, error in runs if error <= bound]
    return min(times) if times else None


def show(value):
    return "-" if value is None else f"{value * 1e3:.1f}"


def block(model, count: int, repeat: int) -> None:
    """ms per solve of ``count`` thetas solved in order, with and without a Reuse."""
    thetas = np.linspace(0.1, 10, count)

    def run(tol, shared):
        reuse = Reuse() if shared and Reuse is not None else None
        options = {} if reuse is None else {"reuse": reuse}
        return [solve(Problem(model, float(theta)), tol=tol, **options) for theta in thetas]

    reference = [s.J for s in run(1e-9, False)]
    print(f"\na block of {count} thetas in 0.1-10, a = 0.9 (Reuse {'shared' if Reuse else 'absent'}): "
          f"ms of CPU per solve, median of {repeat}")
    for tol in (1e-4, 1e-6, 1e-9):
        times = {False: [], True: []}
        for _ in range(repeat):
            for shared in (False, True):
                started = time.process_time()  # CPU: steadier than the wall on a shared machine
                solutions = run(tol, shared)
                times[shared].append((time.process_time() - started) / count)
        error = max(abs(s.J - J) / J for s, J in zip(solutions, reference))
        one, shared = (statistics.median(times[k]) * 1e3 for k in (False, True))
        print(f"  tol {tol:g}: one by one {one:.2f} ms, in a block {shared:.2f} ms ({shared / one:.2f}x); "
              f"J within {error:.0e} of tol 1e-9's")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--nodes", type=int, default=401)
    parser.add_argument("--block", type=int, default=0, help="then time a block of this many thetas")
    parser.add_argument("--only-block", action="store_true", help="the block only")
    args = parser.parse_args()
    if args.only_block:
        plant = Plant(A=[[0.9]], B=[[1.0]], C=[[1.0]], W=[[1.0]], V=[[1.0]], Q=[[1.0]], R=[[1.0]])
        block(derive(plant), args.block or 40, args.repeat)
        return
    try:
        import mdptoolbox.mdp  # noqa: F401
        toolbox = True
    except ImportError:
        toolbox = False
    print(f"one core, medians of {args.repeat}; ms to a relative error of 1e-4 / 1e-6 in J "
          f"(pymdptoolbox {'installed' if toolbox else 'not installed: pip install -e .[benchmark]'})\n")
    print(f"{'plant':<10} {'theta':>5} | {'solve 1e-4':>10} {'1e-6':>8} | {'dense 1e-4':>10} {'1e-6':>8} | "
          f"{'mdptb 1e-4':>10} {'1e-6':>8} | {'peer/solve 1e-4':>15} {'1e-6':>6}")
    for label, a in (("a = 0.9", 0.9), ("walk", 1.0)):
        model = derive(Plant(A=[[a]], B=[[1.0]], C=[[1.0]], W=[[1.0]], V=[[1.0]], Q=[[1.0]], R=[[1.0]]))
        grid = hand_grid(model, args.nodes)
        for theta in (0.5, 2.0, 5.0):
            reference = reference_J(model, theta)
            methods = {f"solve {tol:g}": (lambda tol=tol: solve(Problem(model, theta), tol=tol).J)
                       for tol in (1e-4, 1e-6, 1e-9)}
            methods |= {f"dense {tol:g}": (lambda tol=tol: dense_rvi(grid, theta, tol)) for tol in TOLERANCES}
            if toolbox:
                methods |= {f"mdptb {tol:g}": (lambda tol=tol: toolbox_rvi(grid, theta, tol)) for tol in TOLERANCES}
            times = {name: [] for name in methods}
            errors = {}
            for _ in range(args.repeat):
                for name, method in methods.items():
                    started = time.perf_counter()
                    J = method()
                    times[name].append(time.perf_counter() - started)
                    errors[name] = abs(J - reference) / reference
            runs = {kind: [(statistics.median(times[name]), errors[name]) for name in methods
                           if name.startswith(kind)] for kind in ("solve", "dense", "mdptb")}
            best = {kind: (fastest_within(runs[kind], 1e-4), fastest_within(runs[kind], 1e-6)) for kind in runs}
            peers = [min((t for t in (best["dense"][i], best["mdptb"][i]) if t is not None), default=None)
                     for i in range(2)]
            ratios = [None if p is None or s is None else p / s for p, s in zip(peers, best["solve"])]
            print(f"{label:<10} {theta:>5.1f} | {show(best['solve'][0]):>10} {show(best['solve'][1]):>8} | "
                  f"{show(best['dense'][0]):>10} {show(best['dense'][1]):>8} | "
                  f"{show(best['mdptb'][0]):>10} {show(best['mdptb'][1]):>8} | "
                  + "  ".join("-" if r is None else f"{r:.2f}x" for r in ratios))
            print(f"{'':<10} {'':>5}   errors: " + ", ".join(
                f"{name} {errors[name]:.0e}" for name in methods if name.startswith("solve") or
                name.endswith(("1e-06", "0.0001", "1e-09"))))

    from value_iteration import paper_method  # benchmarks/value_iteration.py

    paper, theta = model_of("paper"), 1.0
    reference = reference_J(paper, theta)
    print(f"\n2-D, the paper's plant at theta = {theta}: ms and relative error")
    for name, method in (("solve tol 1e-4", lambda: solve(Problem(paper, theta), tol=1e-4).J),
                         ("solve tol 1e-6", lambda: solve(Problem(paper, theta), tol=1e-6).J),
                         ("solve default", lambda: solve(Problem(paper, theta)).J),
                         ("dense 60 x 60, tol 1e-6", lambda: paper_method(paper, theta, tol=1e-6)[0])):
        seconds = []
        for _ in range(max(1, args.repeat // 2)):
            started = time.perf_counter()
            J = method()
            seconds.append(time.perf_counter() - started)
        print(f"  {name:<24} {statistics.median(seconds) * 1e3:>9.1f} ms  {abs(J - reference) / reference:.1e}")
    if args.block:
        plant = Plant(A=[[0.9]], B=[[1.0]], C=[[1.0]], W=[[1.0]], V=[[1.0]], Q=[[1.0]], R=[[1.0]])
        block(derive(plant), args.block, max(1, args.repeat // 2))


if __name__ == "__main__":
    main()
