"""A hand-made grid against ``solve``, paired in one run (issue 29, the peer comparison).

    python benchmarks/peer.py [--repeat 5] [--nodes 101,201,401,801,1601] [--widths 4,6,8] [--block 40]

The peer is what a user would write by hand: the scalar plant's e discretized on
``--nodes`` uniform nodes of [-L, L] (L = ``--widths`` standard deviations of e's spread
without sending, sqrt(Xi / (1 - a^2))), each node's successor spread over the nodes by
Gaussian cell masses (``scipy.special.ndtr``; the edge cells take the tails), and the
average-cost problem h + J = min(theta + E h(xi), e'We + E h(ae + xi)) solved by a dense
relative value iteration in numpy, and by pymdptoolbox's ``RelativeValueIteration`` when
it is installed (``pip install -e .[benchmark]``; its rewards are the costs negated). Each
peer runs at span tolerances 1e-3 .. 1e-7 on every grid; ``solve`` at ``tol`` 1e-4, 1e-6
and its default. Errors are relative to a refined ``solve`` (spacing 0.05 sd of xi, the
box 1.5 times the automatic one).

A one-off solve counts its own grid's set-up, so the peer's time is its grid's build
(the discretization) and its solve, both timed in each run. "to 1e-4" is the fastest such
run of a method over the grids and tolerances whose error is within 1e-4, "to 1e-6"
within 1e-6 ("-" when none is). The "solve only" columns are the peer's iteration alone,
its matrices reused (as in a sweep over the thetas of one system, where one grid serves
every theta), so that nobody reads the build+solve figure as the peer's whole story.
Times are medians of ``--repeat`` runs, the methods alternated within each repeat; a
first pass measures every run's error, and only the loosest tolerance within each bound
on each grid is then timed (a tighter one on the same grid is never faster).

Plants: a = 0.9 (B = C = W = V = Q = R = 1, as the tiny sweep) and the random walk
a = 1, at theta 0.5, 2, 5. In 2-D (the paper's plant) the dense peer is
benchmarks/value_iteration.py's paper method (60 x 60 cells: a 3600 x 3600 matrix);
at theta = 1 only, as its cost grows as cells^4.

``--against PATH`` (another checkout, e.g. the last release's) times that checkout's
``solve`` too, in a process of its own started in each repeat, alternated with this
tree's (its figures: "there"); the peers are the same.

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
import scipy.special  # noqa: E402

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

TOLERANCES = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7)
BOUNDS = (1e-4, 1e-6)


def hand_grid(model, nodes: int, width: float = 6.0):
    """The peer's MDP: nodes, the wait and restart transition matrices, the waiting cost."""
    a, xi = float(model.plant.A[0, 0]), float(model.Xi[0, 0])
    spread = np.sqrt(xi / max(1 - a * a, 0.05))  # the random walk: as a = 0.975
    e = np.linspace(-width * spread, width * spread, nodes)
    edges = np.concatenate([[-np.inf], (e[1:] + e[:-1]) / 2, [np.inf]])
    std = np.sqrt(xi)
    wait = np.diff(scipy.special.ndtr((edges[None, :] - a * e[:, None]) / std), axis=1)
    restart = np.diff(scipy.special.ndtr(edges / std))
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


_THERE = """
import time
from workers.model import Plant, derive
from workers.problem import Problem
from workers.value_iteration import solve
model = derive(Plant(A=[[{a!r}]], B=[[1.0]], C=[[1.0]], W=[[1.0]], V=[[1.0]], Q=[[1.0]], R=[[1.0]]))
for tol in (1e-4, 1e-6, 1e-9):
    solve(Problem(model, {theta!r}), tol=tol)  # its first solve imports and warms, as here
for tol in (1e-4, 1e-6, 1e-9):
    started = time.perf_counter()
    J = solve(Problem(model, {theta!r}), tol=tol).J
    print(time.perf_counter() - started, repr(J))
"""


def _run_in(tree: Path, code: str) -> list[str]:
    """The words ``python -c code`` prints, run in the checkout ``tree`` with its own code."""
    import subprocess

    done = subprocess.run([sys.executable, "-c", code], cwd=tree, check=True, capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(tree)})
    return done.stdout.split()


def peer_runs(model, theta, reference, nodes, widths, toolbox):
    """The peer's runs worth timing: for each peer, grid and bound, the loosest tolerance
    whose error is within the bound. {name: (peer, nodes, width, tol, error)}."""
    peers = {"dense": dense_rvi} | ({"mdptb": toolbox_rvi} if toolbox else {})
    runs = {}
    for count in nodes:
        for width in widths:
            grid = hand_grid(model, count, width)
            for peer, method in peers.items():
                errors = {tol: abs(method(grid, theta, tol) - reference) / reference for tol in TOLERANCES}
                for bound in BOUNDS:
                    within = [tol for tol in TOLERANCES if errors[tol] <= bound]
                    if within:
                        tol = max(within)
                        runs[f"{peer} {count} {width:g} {tol:g}"] = (peer, count, width, tol, errors[tol])
    return runs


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
    parser.add_argument("--nodes", default="101,201,401,801,1601", help="the hand grids' node counts")
    parser.add_argument("--widths", default="4,6,8", help="the hand grids' half-widths, in spreads of e")
    parser.add_argument("--against", type=Path, help="time this checkout's solve too, alternated")
    parser.add_argument("--block", type=int, default=0, help="then time a block of this many thetas")
    parser.add_argument("--only-block", action="store_true", help="the block only")
    args = parser.parse_args()
    if args.only_block:
        plant = Plant(A=[[0.9]], B=[[1.0]], C=[[1.0]], W=[[1.0]], V=[[1.0]], Q=[[1.0]], R=[[1.0]])
        block(derive(plant), args.block or 40, args.repeat)
        return
    nodes = [int(k) for k in args.nodes.split(",")]
    widths = [float(w) for w in args.widths.split(",")]
    try:
        import mdptoolbox.mdp  # noqa: F401
        toolbox = True
    except ImportError:
        toolbox = False
    peers = ("dense", "mdptb") if toolbox else ("dense",)
    print(f"one core, medians of {args.repeat}; ms to a relative error of 1e-4 / 1e-6 in J; the peer on "
          f"{args.nodes} nodes, {args.widths} spreads, build (scipy.special.ndtr) + solve "
          f"(pymdptoolbox {'installed' if toolbox else 'not installed: pip install -e .[benchmark]'})\n")
    print(f"{'plant':<8} {'theta':>5} | {'solve 1e-4':>10} {'1e-6':>6} | "
          + " | ".join(f"{peer + ' 1e-4':>10} {'1e-6':>6}" for peer in peers)
          + f" | {'solve only 1e-4':>15} {'1e-6':>6} | {'peer/solve 1e-4':>15} {'1e-6':>6}"
          + (f" | {'there 1e-4':>10} {'1e-6':>6} | {'peer/there 1e-4':>15} {'1e-6':>6}" if args.against else ""))
    for label, a in (("a = 0.9", 0.9), ("walk", 1.0)):
        model = derive(Plant(A=[[a]], B=[[1.0]], C=[[1.0]], W=[[1.0]], V=[[1.0]], Q=[[1.0]], R=[[1.0]]))
        for theta in (0.5, 2.0, 5.0):
            reference = reference_J(model, theta)
            runs = peer_runs(model, theta, reference, nodes, widths, toolbox)
            solves = {tol: (lambda tol=tol: solve(Problem(model, theta), tol=tol).J) for tol in (1e-4, 1e-6, 1e-9)}
            names = [f"solve {tol:g}" for tol in solves] + list(runs)
            times = {name: [] for name in names}  # the whole run's seconds
            iterations = {name: [] for name in runs}  # the peer's solve alone
            errors = {}
            there = {tol: [] for tol in solves}  # --against: that checkout's solves
            there_errors = {}
            for _ in range(args.repeat):
                if args.against:
                    words = _run_in(args.against, _THERE.format(a=a, theta=theta))
                    for tol, seconds, J in zip(solves, words[::2], words[1::2]):
                        there[tol].append(float(seconds))
                        there_errors[tol] = abs(float(J) - reference) / reference
                for name in names:  # alternated: every method once a repeat
                    started = time.perf_counter()
                    if name in runs:
                        peer, count, width, tol, errors[name] = runs[name]
                        grid = hand_grid(model, count, width)
                        built = time.perf_counter()
                        (dense_rvi if peer == "dense" else toolbox_rvi)(grid, theta, tol)
                        iterations[name].append(time.perf_counter() - built)
                    else:
                        J = solves[float(name.split()[1])]()
                        errors[name] = abs(J - reference) / reference
                    times[name].append(time.perf_counter() - started)
            median = {name: statistics.median(values) for name, values in times.items()}
            ours = [fastest_within([(median[f"solve {tol:g}"], errors[f"solve {tol:g}"])
                                    for tol in solves], bound) for bound in BOUNDS]
            whole = {peer: [fastest_within([(median[name], runs[name][4]) for name in runs
                                            if runs[name][0] == peer], bound) for bound in BOUNDS] for peer in peers}
            alone = [fastest_within([(statistics.median(iterations[name]), runs[name][4]) for name in runs], bound)
                     for bound in BOUNDS]
            best = [min((whole[peer][i] for peer in peers if whole[peer][i] is not None), default=None)
                    for i in range(len(BOUNDS))]
            ratios = [None if p is None or o is None else p / o for p, o in zip(best, ours)]
            def ratio_columns(values):
                return " ".join(f"{'-' if r is None else f'{r:.2f}x':>{15 if i == 0 else 6}}"
                                for i, r in enumerate(values))

            line = (f"{label:<8} {theta:>5.1f} | {show(ours[0]):>10} {show(ours[1]):>6} | "
                    + " | ".join(f"{show(whole[peer][0]):>10} {show(whole[peer][1]):>6}" for peer in peers)
                    + f" | {show(alone[0]):>15} {show(alone[1]):>6} | " + ratio_columns(ratios))
            if args.against:
                theirs = [fastest_within([(statistics.median(there[tol]), there_errors[tol]) for tol in solves], bound)
                          for bound in BOUNDS]
                line += (f" | {show(theirs[0]):>10} {show(theirs[1]):>6} | "
                         + ratio_columns([None if p is None or o is None else p / o for p, o in zip(best, theirs)]))
            print(line, flush=True)
            for i, bound in enumerate(BOUNDS):  # which run was the peer's fastest, and its parts
                candidates = [name for name in runs if runs[name][4] <= bound]
                if candidates:
                    name = min(candidates, key=lambda n: median[n])
                    peer, count, width, tol, error = runs[name]
                    build = median[name] - statistics.median(iterations[name])
                    print(f"{'':<8} {'':>5}   to {bound:g}: {peer} on {count} nodes, {width:g} spreads, tol {tol:g}: "
                          f"build {build * 1e3:.2f} + solve {statistics.median(iterations[name]) * 1e3:.2f} ms, "
                          f"error {error:.0e}")
            print(f"{'':<8} {'':>5}   errors: " + ", ".join(
                f"solve {tol:g} {errors[f'solve {tol:g}']:.0e}" for tol in solves))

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
