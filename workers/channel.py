"""Many loops on one channel: the budget solution, its bound and the schedulers (docs/model.md section 9).

N independent loops share one channel. Loop i solves its own scheduling problem at a
common price theta; J_i*(theta) is concave and its derivative is the VoI law's stationary
attempt rate rate_i(theta) (``Solution.rate``).

1. **The budget solution** at an average budget of R attempts a step: the price
   theta*(R) with sum_i rate_i(theta*) = R, found by root finding on fresh solves (never
   by interpolating a theta grid). Each loop runs its VoI law at theta*; its regulation
   is reg_i = J_i* - theta* rate_i, and the least total regulation is
   sum_i J_i*(theta*) - theta* R = sum_i reg_i. For R >= N the budget does not bind:
   every loop sends every step (theta* = 0), and a loop's regulation is then that of
   "always send", tr(H Xi) with H = loss (W + A'HA) (``workers.problem.tail_weight``):
   under always send h(e) = const + e'He, and the Bellman equation
   e'He + J = loss e'We + E (1 - gamma)^2 (Ae)'H(Ae) + tr(H Xi) gives J = tr(H Xi)
   (0 without loss).
2. **The bound** for a channel of m slots a step is the budget solution at R = m: a
   schedule that never sends more than m loops a step meets the average budget m, and
   the dual bound sum_i J_i*(theta) - theta R holds at every theta.
3. **The schedulers**, simulated jointly on common random numbers (loop i's xi and its
   drop coins at step k are the same for every policy and slot count): each step the m
   loops ranked first by the policy attempt (every slot is used; a lost packet still
   uses its slot), with

   - ``voi_index``: VoI_i(e_i) at theta*(m), each loop's own value function (beyond its
     grid, the solver's tail: h = const + e'He, h = theta without loss);
   - ``largest_error``: e_i'W_i e_i, W the problem's stage weight;
   - ``round_robin``: a fixed cyclic order.

   The cost reported is the total regulation, sum_i of the average (1 - delta gamma)
   e_i'W_i e_i (the stage cost without theta), with its standard error over trials.

The solver's rate is the fixed law's attempt count under the same corrected quadrature
as J* (docs/model.md section 11): continuous in theta on a fixed grid, and within 2e-5 of
an independent reference in 1-D and 4e-4 of dJ*/dtheta in 2-D to 4-D (refined grids, or
the isotropic plants' radial reference). On
the automatic grid the box scales with theta, and the rate can still jump where the node
count changes, by far less than before (the stationary pass's rate jumped by 1e-3 on the
paper's plant at theta 0.204, and by 3.7% a loop on the scalar plant at 0.2712; on the
three loops of benchmarks/channel_price.py the bracket closed on a jump of 3.1e-8 at R = 1
and on none at R = 0.5). So the root finding brackets the price, and stops when the
rates sum to R within ``RATE_TOL``, or
when the bracket [theta_low, theta_high] is so narrow that mixing its two ends' laws
costs next to nothing: the mixture, with the weight w on the lower end's laws that meets
R exactly, is a randomised law on the budget, and its total regulation P exceeds the
dual bound D(theta) = sum_i J_i*(theta) - theta R (at either end) by at most
(theta_high - theta_low) (rate sum at theta_low - rate sum at theta_high). The bracket
closes once that is below ``GAP_RTOL`` sum_i J_i*, far below the solver's own accuracy
of J* (1e-4), and its ends are within ``THETA_RTOL`` of each other. Such a budget
records the jump (``BudgetSolution.jump``) and the weight. The bound reported is D,
certified at every theta; the budget's regulation is P.

theta*(R) is as exact as the rates: on those loops within 1.2e-5 (R = 1) and 5.3e-5
(R = 0.5) of where refined grids' dJ*/dtheta sum to R, against 6.1e-4 and 4.9e-3 on the
stationary pass's rates. ``solve`` takes no starting point, so
solves are cached (by theta, for all loops) rather than warm-started.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from workers.errors import ArgumentError
from workers.monte_carlo import _kernels, seeds
from workers.monte_carlo._checks import check_count
from workers.monte_carlo.time_domain import lost_coins, standard_noise
from workers.problem import Problem
from workers.stopping import checkpoint
from workers.value_iteration import THETA_CEILING, Solution, largest_theta, solve, voi_of_waiting

__all__ = ["SCHEDULERS", "RATE_TOL", "GAP_RTOL", "THETA_RTOL", "BudgetSolution", "Schedules", "BudgetSolver",
           "UnreachableBudget",
           "always_send_regulation", "channel_values", "extended_voi", "schedules"]

SCHEDULERS = ("voi_index", "largest_error", "round_robin")
"""The channel schedulers of docs/model.md section 9, in their declared order."""

RATE_TOL = 1e-8
"""The root finding stops when the rates at theta sum to R within this."""

GAP_RTOL = 1e-6
"""... or when mixing the laws at its bracket's ends costs at most this (relative to sum J*) ..."""

THETA_RTOL = 1e-3
"""... and its ends are this close (relative), so that theta* means one price."""

_MAX_STEPS = 80  # bracket steps and root-finding steps each, per budget
_MEMORY_FLOATS = 1 << 23  # noise draws per chunk of trials, over all loops (64 MB)


@dataclass(frozen=True)
class BudgetSolution:
    """The least total regulation at an average budget of R attempts a step.

    Attributes
    ----------
    budget : float
        R.
    theta : float
        theta*(R); 0 when R >= N (every loop sends every step).
    rates : ndarray, shape (N,)
        Each loop's attempt rate at theta* (1 when R >= N).
    regulations : ndarray, shape (N,)
        reg_i = J_i* - theta* rate_i.
    total : float
        sum_i reg_i, the least total regulation.
    dual : float
        The dual bound sum_i J_i*(theta) - theta R at theta* (with the lower end J_low of
        each solve's bracket on J_i*), a lower bound on the total
        regulation of every law that meets the budget; ``total`` up to the mixing gap
        (see the module docstring).
    J : ndarray, shape (N,)
        J_i*(theta*) (the always-send regulation when R >= N).
    solutions : tuple of Solution, or None
        Each loop's solution at theta* (at the side of the larger weight when ``jump`` is
        not 0); None when R >= N.
    jump : float
        0, or the jump of sum_i rate_i across theta* that the bracket closed on: the
        solution then runs the laws at the bracket's two ends with the weights that meet R.
    weight : float
        The weight of the lower end's laws (1 when ``jump`` is 0).
    solves : int
        Fresh solves this budget cost (cached ones not counted).
    """

    budget: float
    theta: float
    rates: np.ndarray
    regulations: np.ndarray
    total: float
    dual: float
    J: np.ndarray
    solutions: tuple | None
    jump: float = 0.0
    weight: float = 1.0
    solves: int = 0


@dataclass(frozen=True)
class Schedules:
    """The channel schedulers simulated jointly (common random numbers).

    Attributes
    ----------
    slots : tuple of int, length S
    policies : tuple of str, length P
    cost, cost_se : ndarray, shape (S, P)
        Total regulation (the loops' average (1 - delta gamma) e'We, summed) and its
        standard error over trials.
    rates : ndarray, shape (S, P, N)
        Each loop's attempt rate.
    per_trial : ndarray, shape (S, P, trials)
        Each trial's total regulation (for paired comparisons of policies).
    trials, horizon : int
    seed : tuple
        (entropy, spawn_key) of the seed.
    """

    slots: tuple
    policies: tuple
    cost: np.ndarray
    cost_se: np.ndarray
    rates: np.ndarray
    per_trial: np.ndarray
    trials: int
    horizon: int
    seed: tuple
    method: str = ("joint time-domain runs from e = 0; each loop's xi and drop coins shared by every "
                   "policy and slot count; the m loops ranked first attempt, a lost packet uses its slot")


def always_send_regulation(problem: Problem) -> float:
    """The regulation of sending every step: tr(H Xi), H = loss (W + A'HA); 0 without loss."""
    return float(np.trace(problem.tail @ problem.model.Xi))


def _check_problems(problems) -> tuple:
    problems = tuple(problems)
    if not problems or not all(isinstance(p, Problem) for p in problems):
        raise ArgumentError("problems: must be a non-empty sequence of workers.problem.Problem")
    return problems


def _check_budget(budget) -> float:
    value = float(budget) if isinstance(budget, (int, float, np.integer, np.floating)) and not isinstance(
        budget, (bool, np.bool_)) else math.nan
    if not (math.isfinite(value) and value > 0):
        raise ArgumentError(f"budgets: each must be a finite number > 0, got {budget!r}")
    return value


class UnreachableBudget(ArgumentError):
    """A budget below the rates at the largest price the solver takes (``largest_theta``
    of the loop with the smallest): its price would run away."""

    def __init__(self, budget: float, rate: float, ceiling: float, field: str = "budgets"):
        self.budget, self.rate, self.ceiling = budget, rate, ceiling
        super().__init__(
            f"{field}: {budget:g} is below {rate:.4g}, the attempt rate at the largest price the "
            f"solver takes (theta {ceiling:.6g}, {THETA_CEILING:.0e} times tr(M Xi)); "
            f"ask for at least {rate:.4g}")


class BudgetSolver:
    """Budget solutions of one set of loops, sharing their solves.

    Every solve is cached by (loop, theta), and a new budget's root finding starts from
    the bracket that the solves so far give: budgets close to one another cost a few
    solves each.

    Parameters
    ----------
    problems : sequence of Problem
        One per loop; each is solved at other thetas with ``problem.at(theta)``.
    solver_options : dict, optional
        Keyword arguments of ``workers.value_iteration.solve``.
    """

    def __init__(self, problems: Sequence[Problem], solver_options: dict | None = None):
        self.problems = _check_problems(problems)
        self.solver_options = dict(solver_options or {})
        self._solved: dict[float, tuple] = {}
        self.solves = 0
        self.ceiling = min(largest_theta(problem) for problem in self.problems)
        """The largest theta solved: the smallest of the loops' ``largest_theta``."""

    def solutions(self, theta: float) -> tuple:
        """Each loop's ``Solution`` at ``theta`` (fresh, or cached from an earlier call)."""
        if theta not in self._solved:
            self._solved[theta] = tuple(solve(problem.at(theta), **self.solver_options)
                                        for problem in self.problems)
            self.solves += len(self.problems)
        return self._solved[theta]

    def total_rate(self, theta: float) -> float:
        return float(sum(solution.rate for solution in self.solutions(theta)))

    def _total_J(self, x: float) -> float:
        return float(sum(solution.J for solution in self.solutions(math.exp(x))))

    def _bracket(self, budget: float) -> tuple:
        """(theta_low, theta_high) with total_rate(low) > budget > total_rate(high)."""
        above = [t for t in self._solved if self.total_rate(t) > budget]
        below = [t for t in self._solved if self.total_rate(t) <= budget]
        low, high = (max(above) if above else None), (min(below) if below else None)
        start = min(low or high or 1.0, self.ceiling)
        for _ in range(_MAX_STEPS):
            if low is not None and high is not None:
                return low, high
            if start == self.ceiling and low is not None:
                raise UnreachableBudget(budget, self.total_rate(start), self.ceiling)
            start = start / 4 if low is None else min(start * 4, self.ceiling)  # a lower price sends more
            if self.total_rate(start) > budget:
                low = start
            else:
                high = start
        raise ArgumentError(f"budgets: no price found whose rates bracket the budget {budget:g}")

    def price(self, budget: float) -> tuple:
        """(theta_low, theta_high): theta*(R) bracketed; the two ends are the same theta
        unless the bracket closed on a jump of the rates' sum (see the module docstring).

        Illinois false position on log theta (the rates are smooth in it between jumps),
        with a bisection whenever a step fails to halve the bracket.
        """
        low, high = self._bracket(budget)
        x_low, x_high = math.log(low), math.log(high)
        f_low, f_high = self.total_rate(low) - budget, self.total_rate(high) - budget
        kept = 0
        width = x_high - x_low
        for _ in range(_MAX_STEPS):
            if abs(f_low) <= RATE_TOL:
                return math.exp(x_low), math.exp(x_low)
            if abs(f_high) <= RATE_TOL:
                return math.exp(x_high), math.exp(x_high)
            if x_high - x_low <= THETA_RTOL and (
                    (math.exp(x_high) - math.exp(x_low)) * (f_low - f_high) <= GAP_RTOL * self._total_J(x_low)):
                return math.exp(x_low), math.exp(x_high)
            x = x_low + f_low / (f_low - f_high) * (x_high - x_low)
            if not (x_low < x < x_high) or x_high - x_low > width / 2:
                x, width = (x_low + x_high) / 2, x_high - x_low  # bisect
            f = self.total_rate(math.exp(x)) - budget
            if f > 0:
                x_low, f_low = x, f
                f_high, kept = (f_high / 2 if kept > 0 else f_high), 1
            else:
                x_high, f_high = x, f
                f_low, kept = (f_low / 2 if kept < 0 else f_low), -1
        return math.exp(x_low), math.exp(x_high)

    def solve(self, budget: float) -> BudgetSolution:
        """The budget solution at R = ``budget`` (see the module docstring)."""
        budget = _check_budget(budget)
        before = self.solves
        count = len(self.problems)
        if budget >= count:
            J = np.array([always_send_regulation(problem) for problem in self.problems])
            return BudgetSolution(budget=budget, theta=0.0, rates=np.ones(count), regulations=J.copy(),
                                  total=float(J.sum()), dual=float(J.sum()), J=J, solutions=None)
        low, high = self.price(budget)
        sides = [self.solutions(low), self.solutions(high)]
        rates = [np.array([s.rate for s in side]) for side in sides]
        J = [np.array([s.J for s in side]) for side in sides]
        jump = 0.0 if low == high else float(rates[0].sum() - rates[1].sum())
        # the weight of the lower end that meets the budget (1 when the ends agree)
        weight = 1.0 if low == high else float((budget - rates[1].sum()) / jump)
        theta = low if weight >= 0.5 else high
        mixed_rates = weight * rates[0] + (1 - weight) * rates[1]
        mixed_J = weight * J[0] + (1 - weight) * J[1]
        # each end's law pays its own price: reg = J - theta rate at each end, mixed
        regulations = weight * (J[0] - low * rates[0]) + (1 - weight) * (J[1] - high * rates[1])
        # J_low: the lower end of each solve's bracket on J*, so that the bound is one
        J_low = [np.array([s.J_low for s in side]) for side in sides]
        dual = max(float(J_low[0].sum()) - low * budget, float(J_low[1].sum()) - high * budget)
        return BudgetSolution(
            budget=budget, theta=theta, rates=mixed_rates, regulations=regulations,
            total=float(regulations.sum()), dual=dual, J=mixed_J,
            solutions=sides[0] if weight >= 0.5 else sides[1], jump=jump, weight=weight,
            solves=self.solves - before,
        )


def extended_voi(solution: Solution, e: np.ndarray) -> np.ndarray:
    """VoI(e) at points of shape (..., n), also beyond the solver's grid.

    Where ``Solution.value_of_information`` is NaN (Ae beyond its output grid) the law
    sends, and h is the solver's tail there, h = const + e'He (the constant is theta
    without loss, H = 0): E h(Ae + xi) = const + (Ae)'H(Ae) + tr(H Xi).
    """
    e = np.asarray(e, dtype=float)
    voi = solution.value_of_information(e)
    beyond = ~np.isfinite(voi)
    if not beyond.any():
        return voi
    operator = solution._operator
    coordinates = operator.coordinates
    far = e[beyond]
    z = far @ coordinates.to_z.T
    quadratic = np.einsum("qi,ij,qj->q", z, coordinates.weight_white, z)
    if solution.loss:
        moved = z @ coordinates.A_white.T
        expected = solution._tail_constant + operator.tail_expected(moved.T)
    else:
        expected = solution.theta
    voi = voi.copy()
    voi[beyond] = voi_of_waiting(quadratic + expected, solution.theta, solution.J, solution.loss)
    return voi


def schedules(problems: Sequence[Problem], bounds: dict, *, slots: Sequence[int], policies: Sequence[str],
              trials: int, horizon: int, seed) -> Schedules:
    """Simulate the channel schedulers jointly, from e = 0 (see the module docstring).

    Parameters
    ----------
    problems : sequence of Problem, length N
    bounds : dict
        slot count m -> its ``BudgetSolution`` at R = m (voi_index ranks by VoI at
        theta*(m); not needed for m >= N).
    slots : sequence of int >= 1, length S
    policies : sequence of str, a subset of ``SCHEDULERS``, length P
    trials, horizon : int
    seed : int or numpy.random.SeedSequence

    Returns
    -------
    Schedules
    """
    problems = _check_problems(problems)
    slots = tuple(check_count("slots", m) for m in slots)
    policies = tuple(policies)
    unknown = [p for p in policies if p not in SCHEDULERS]
    if unknown or not policies:
        raise ArgumentError(f"policies: expected a non-empty subset of {SCHEDULERS}, got {policies!r}")
    trials, horizon = check_count("trials", trials), check_count("horizon", horizon)
    root = seeds.child(seeds.root(seed), seeds.CHANNEL)
    count = len(problems)
    configurations = [(m, policy) for m in slots for policy in policies]
    per_trial = np.empty((len(configurations), trials))
    attempts = np.zeros((len(configurations), count))
    chunk = max(1, _MEMORY_FLOATS // (horizon * sum(p.n for p in problems)))
    for start in range(0, trials, chunk):
        block = range(start, min(start + chunk, trials))
        waited, sent = _simulate(problems, bounds, configurations, root, block, horizon)
        per_trial[:, block.start:block.stop] = waited.sum(axis=1) / horizon
        attempts += sent.sum(axis=2)
    cost = per_trial.mean(axis=1)
    cost_se = per_trial.std(axis=1, ddof=1) / math.sqrt(trials) if trials > 1 else np.full(len(cost), math.nan)
    shape = (len(slots), len(policies))
    return Schedules(
        slots=slots, policies=policies, cost=cost.reshape(shape), cost_se=cost_se.reshape(shape),
        rates=(attempts / (trials * horizon)).reshape(shape + (count,)),
        per_trial=per_trial.reshape(shape + (trials,)), trials=trials, horizon=horizon,
        seed=seeds.record(seeds.root(seed)),
    )


def _simulate(problems, bounds, configurations, root, block, horizon):
    """One chunk of trials of every configuration (m, policy) at once.

    Returns (waited, sent), each of shape (configurations, N, len(block)): the sums of
    each loop's waiting cost and of its attempts.
    """
    count, width = len(problems), len(block)
    columns = len(configurations) * width
    factors = [_kernels.psd_sqrt(p.model.Xi) for p in problems]
    draws = [np.ascontiguousarray(standard_noise(root, loop, block, horizon, p.n).transpose(1, 2, 0))
             for loop, p in enumerate(problems)]  # (horizon, n, trials)
    coins = [lost_coins(root, loop, block, horizon, p.loss) for loop, p in enumerate(problems)]
    slots = np.repeat([m for m, _ in configurations], width)
    e = [np.zeros((p.n, columns)) for p in problems]
    waited = np.zeros((count, columns))
    sent = np.zeros((count, columns))
    policy_of = np.repeat([policy for _, policy in configurations], width)
    voi_blocks = [(slice(c * width, (c + 1) * width), bounds[m].solutions)
                  for c, (m, policy) in enumerate(configurations) if policy == "voi_index" and m < count]
    largest = policy_of == "largest_error"
    robin = policy_of == "round_robin"
    loops = np.arange(count)[:, None]
    everywhere = np.arange(columns)
    for k in range(horizon):
        checkpoint()
        quadratic = np.stack([_kernels.quadratic(e_i, p.weight) for e_i, p in zip(e, problems)])
        scores = np.zeros((count, columns))
        scores[:, largest] = quadratic[:, largest]
        # round_robin: at step k the loops k m, ..., k m + m - 1 (mod N) rank first
        scores[:, robin] = -((loops - k * slots[robin]) % count)
        for where, solutions in voi_blocks:
            for loop, solution in enumerate(solutions):
                scores[loop, where] = extended_voi(solution, e[loop][:, where].T)
        lost = np.stack([np.zeros(columns, dtype=bool) if coin is None else np.tile(coin[:, k], len(configurations))
                         for coin in coins])
        order = np.argsort(-scores, axis=0, kind="stable")
        attempt = np.zeros((count, columns), dtype=bool)
        used = np.zeros(columns, dtype=np.int64)
        for place in range(count):
            here = used < slots
            attempt[order[place], everywhere] = here
            used += here  # a lost packet still uses its slot
        sent += attempt
        for loop, p in enumerate(problems):
            delivered = attempt[loop] & ~lost[loop]
            waited[loop] += np.where(delivered, 0.0, quadratic[loop])
            xi = _kernels.apply(factors[loop], draws[loop][k])
            moved = _kernels.apply(p.model.plant.A, e[loop])
            moved.reshape(p.n, len(configurations), width)[...] += xi[:, None, :]
            fresh = np.tile(xi, len(configurations))
            np.copyto(moved, fresh, where=delivered)
            e[loop] = moved
    shape = (count, len(configurations), width)
    return waited.reshape(shape).transpose(1, 0, 2), sent.reshape(shape).transpose(1, 0, 2)


def channel_values(problems, *, budgets, slots, policies, trials, horizon, seed,
                   solver_options) -> dict[str, np.ndarray]:
    """Every channel variable of a sweep (docs/dataset.md: the ``channel_*`` variables).

    Parameters
    ----------
    problems : sequence of Problem, length N
        One per loop (any theta: each is solved at others).
    budgets : sequence of float > 0, length B
    slots : sequence of int >= 1, length S
    policies : sequence of str, a subset of ``SCHEDULERS``, length P
    trials, horizon : int
        The joint simulation's runs and their steps.
    seed : int or numpy.random.SeedSequence
    solver_options : dict
        Keyword arguments of ``workers.value_iteration.solve``.

    Returns
    -------
    dict of ndarray
        channel_theta, channel_regulation (B,); channel_rate, channel_loop_regulation
        (B, N); channel_bound (S,); channel_cost, channel_cost_se (S, P); channel_rates
        (S, P, N).
    """
    solver = BudgetSolver(problems, solver_options)
    budgets = [_check_budget(b) for b in budgets]
    slots = [check_count("slots", m) for m in slots]
    # the bounds' budgets too, solved in increasing order of theta's bracket
    solved = {R: solver.solve(R) for R in sorted(set(budgets) | {float(m) for m in slots})}
    bounds = {m: solved[float(m)] for m in slots}
    simulated = schedules(solver.problems, bounds, slots=slots, policies=policies, trials=trials,
                          horizon=horizon, seed=seed)
    count = len(solver.problems)
    return {
        "channel_theta": np.array([solved[R].theta for R in budgets]),
        "channel_regulation": np.array([solved[R].total for R in budgets]),
        "channel_rate": np.array([solved[R].rates for R in budgets]).reshape(len(budgets), count),
        "channel_loop_regulation": np.array([solved[R].regulations for R in budgets]).reshape(len(budgets), count),
        "channel_bound": np.array([bounds[m].dual for m in slots]),
        "channel_cost": simulated.cost,
        "channel_cost_se": simulated.cost_se,
        "channel_rates": simulated.rates,
    }
