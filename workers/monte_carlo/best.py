"""Every law at the best parameter its search curve found, on numbers independent of the search.

The search picks the lowest point of a noisy curve, so the curve's own value there is
biased low; these estimates run on streams of their own (see ``seeds``), so they carry
no selection bias. Two estimators (``ESTIMATORS``):

``"renewal"`` (the default)
    Unbiased. Each send restarts e at xi, so every law runs in independent cycles and
    J = (theta + E R) / E tau (docs/model.md section 6), whatever its send region: cycles
    are simulated from e = xi until the law sends. Each estimate runs whole cycles
    until they add up to ``RENEWAL_STEPS * trials * horizon`` steps, so its standard
    error is below that of the time-domain protocol at the same ``trials`` and
    ``horizon`` (the two have the same variance per simulated step). That is the
    budget: blocks of cycles are sized by it (the first from the law's known send rate
    where it has one, each later one from the mean cycle length so far), so an
    estimate simulates 1.25-1.5 x trials x horizon steps while a cycle is short next
    to that (its mean under a tenth of it), and one cycle more at most otherwise.
    ``cost_se`` is the standard error of those steps: it scales as 1 / sqrt(trials x
    horizon), and is what 1.25 x trials x horizon steps of the law can give, no
    smaller. On a lossy link the voi laws' steps are those of their cycles (each
    attempt's coin integrated out where it lands, the rest drawn). The threshold
    laws and greedy share one batch of cycles over every theta (a threshold drops out
    of the batch once its steps are reached); the voi law runs its own cycles per
    theta; periodic is exact. ``cost_se`` is the ratio estimator's delta-method
    standard error, and ``cost_std`` the standard deviation of the average cost of one
    stationary run of ``horizon`` steps (the asymptotic variance per step over
    ``horizon``): the band the paper draws, without its start at e = 0.
``"runs_from_zero"``
    The paper's protocol: ``trials`` runs of ``horizon`` steps from e = 0 (``evaluate``),
    every law at one theta on the same streams. ``cost_std`` is the standard deviation
    over trials. Biased low for laws that wait long: a run starts at e = 0, the
    cheapest state, and pays its start-up only once in ``horizon`` steps.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from workers.errors import ArgumentError
from workers.model import Model
from workers.monte_carlo import _kernels, seeds
from workers.monte_carlo._checks import check_count, check_thetas
from workers.monte_carlo.laws import FAMILIES, LAWS, decide, is_solution, resolve
from workers.monte_carlo.excursions import simulate_excursions
from workers.monte_carlo.periodic import periodic_curve
from workers.monte_carlo.renewal import BLOCK, Curves, ratio_estimates
from workers.monte_carlo.time_domain import evaluate
from workers.problem import Problem, check_problem
from workers.stopping import checkpoint

__all__ = ["ESTIMATORS", "RENEWAL_STEPS", "BestCosts", "best_costs", "law_at_best"]

ESTIMATORS = ("renewal", "runs_from_zero")
"""The estimators of ``best_costs`` (and of the sweep file's ``monte_carlo.estimator``)."""

RENEWAL_STEPS = 1.25
"""A renewal estimate simulates this many times ``trials * horizon`` steps of whole cycles."""

METHODS = {
    "renewal": "renewal cycles from e = xi at each policy's best parameter, on streams independent "
               "of the search, until they add up to 1.25 x trials x horizon steps per law (exact for "
               "periodic); cost_se: the ratio estimator's delta-method standard error; cost_std: "
               "the standard deviation of one stationary run of horizon steps "
               "(workers.monte_carlo.best_costs)",
    "runs_from_zero": "the paper's protocol: trials runs of horizon steps from e = 0 at each policy's "
                      "best parameter, on streams independent of the search; cost_std over trials, "
                      "cost_se = cost_std / sqrt(trials); biased low where runs wait long "
                      "(workers.monte_carlo.evaluate)",
}
"""What each estimator's stored cost is, for the dataset's method attributes."""

_MAX_CYCLE_STEPS = 10_000  # a cycle not ended by then is counted as sending (censored)
_FIRST_CYCLES = 4  # the first block of an estimate, when its mean cycle length is not known
_FIRST_AIM = 0.75  # a first block whose mean cycle length is known aims at this share of the budget
_GROWTH = 8  # a block has at most this many times the cycles before it: the mean is still rough
_AIM = 0.85  # a later block aims at this share of the steps left, so that the last overshoots little
_EXACT_VARIANCE_STATES = 4000  # n * (N - 1) beyond this: periodic cost_std is not computed


@dataclass(frozen=True)
class BestCosts:
    """Every law at its best parameter, per theta.

    Arrays are indexed (policy, theta); a theta not asked for holds NaN.

    Attributes
    ----------
    policies : tuple of str, length P
    thetas : ndarray, shape (T,)
    param : ndarray, shape (P, T)
        The best parameter found by the search; theta for greedy, NaN for voi.
    search_cost : ndarray, shape (P, T)
        The curve's cost at that parameter (biased low by the search); NaN for greedy
        and voi.
    cost, cost_std, cost_se, rate, regulation : ndarray, shape (P, T)
        See the module docstring for what each estimator makes of them;
        cost = theta * rate + regulation.
    steps : ndarray, shape (P, T)
        Steps simulated for the estimate (whole cycles, or trials * horizon); 0 where
        exact.
    censored : ndarray, shape (P, T)
        Fraction of renewal cycles cut at 10,000 steps (counted as sending there); 0 for
        the time domain.
    estimator : str
    trials, horizon : int
    delay : str
    seed : tuple
        (entropy, spawn_key). runs_from_zero: theta index t runs on the child key (5, t),
        shared by all policies at that theta so that their differences are sharp.
        renewal: the threshold laws' batch on (6, block), the voi law at theta index t
        on (7, t, block).
    """

    policies: tuple
    thetas: np.ndarray
    param: np.ndarray
    search_cost: np.ndarray
    cost: np.ndarray
    cost_std: np.ndarray
    cost_se: np.ndarray
    rate: np.ndarray
    regulation: np.ndarray
    steps: np.ndarray
    censored: np.ndarray
    estimator: str
    trials: int
    horizon: int
    delay: str
    seed: tuple
    loss: float = 0.0

    def index(self, policy: str) -> int:
        try:
            return self.policies.index(policy)
        except ValueError:
            raise KeyError(f"policy {policy!r} not in {self.policies}") from None


def _first_block(budget: float, length: float = math.nan) -> int:
    """Cycles of an estimate's first block: ``_FIRST_AIM`` of the budget at the expected
    steps of a cycle ``length`` when it is known, else a few (a cycle lasts a step at
    least)."""
    if math.isfinite(length) and length > 0:
        return int(min(BLOCK, max(1, math.floor(_FIRST_AIM * budget / max(length, 1.0)))))
    return int(max(1, min(_FIRST_CYCLES, budget // 4)))


def _next_block(budget: float, steps: float, count) -> int:
    """Cycles of the next block: ``_AIM`` of what the steps left take at the mean cycle
    length so far, at most ``_GROWTH`` times the cycles so far and ``BLOCK`` (at least
    one); 0 once ``budget`` is reached."""
    if steps >= budget:
        return 0
    return int(min(BLOCK, _GROWTH * count, max(1, round(_AIM * (budget - steps) * count / steps))))


def _law_cycles(model: Model, weight, law, budget: float, parent, factor, loss: float = 0.0,
                length: float = math.nan) -> tuple:
    """Whole cycles of one law from e = xi until their lengths add up to ``budget``.

    Returns the sums of (tau, tau^2, R, R^2, R tau) over the cycles, shape (5,), their
    count, how many were censored and the steps simulated (their lengths' sum). The
    blocks are sized so that the steps end close above ``budget`` (``_next_block``). On
    a lossy link, see ``_lossy_law_cycles``.
    """
    if loss:
        return _lossy_law_cycles(model, weight, law, budget, parent, factor, loss, length)
    A, n = model.plant.A, model.n
    sums = np.zeros(5)
    count = censored = 0
    block = 0
    size = _first_block(budget, length)
    while sums[0] < budget:
        rng = seeds.generator(parent, block)
        tau, R = np.zeros(size), np.zeros(size)
        index = np.arange(size)
        waited = np.zeros(size)
        e = _kernels.apply(factor, rng.standard_normal((n, size)))
        step = 1
        while True:
            checkpoint()
            quadratic_form = _kernels.quadratic(e, weight)
            moved = _kernels.apply(A, e)
            delta = decide(law, step, e, quadratic_form, moved)
            if step == _MAX_CYCLE_STEPS:
                censored += int(np.count_nonzero(~delta))
                delta = np.ones_like(delta)
            tau[index[delta]] = step
            R[index[delta]] = waited[delta]
            keep = ~delta
            if not keep.any():
                break
            index, waited, moved = index[keep], waited[keep] + quadratic_form[keep], moved[:, keep]
            e = moved + _kernels.apply(factor, rng.standard_normal((n, moved.shape[1])))
            step += 1
        sums += (tau.sum(), (tau * tau).sum(), R.sum(), (R * R).sum(), (R * tau).sum())
        count += size
        block += 1
        size = _next_block(budget, sums[0], count)
    return sums, count, censored, float(sums[0])


def _lossy_law_cycles(model: Model, weight, law, budget: float, parent, factor, loss: float,
                      length: float = math.nan) -> tuple:
    """``_law_cycles`` on a lossy link: sums of the per-excursion estimates of tau, tau^2,
    R, R^2, R tau, A, A^2, A R, A tau, shape (LOSSY_ROWS,); censored: the excursions
    still undelivered at the cap.

    Each attempt's coin is integrated out where it lands, the rest drawn: an attempt
    adds (1 - loss) times its (step, waiting cost) and one attempt, then the excursion
    goes on with probability ``loss`` (a coin from its stream). The sum over the
    attempts reached has the mean of the cycle's (tau, R, A), as the coins integrated
    out over every later attempt would give, but an excursion simulates the steps of
    one cycle, not the steps until its delivery is certain: ``budget`` counts the steps
    simulated (the fourth value returned)."""
    A, n = model.plant.A, model.n
    sums = np.zeros(9)
    count = simulated = 0
    censored = 0.0
    block = 0
    size = _first_block(budget, length)
    while simulated < budget:
        rng = seeds.generator(parent, block)
        finished = np.zeros((3, size))  # tau, R, attempts of the finished excursions
        means = np.zeros((3, size))
        index = np.arange(size)
        waited = np.zeros(size)
        e = _kernels.apply(factor, rng.standard_normal((n, size)))
        step = 1
        while True:
            checkpoint()
            simulated += e.shape[1]
            quadratic_form = _kernels.quadratic(e, weight)
            moved = _kernels.apply(A, e)
            delta = decide(law, step, e, quadratic_form, moved)
            means += ((1 - loss) * step * delta, (1 - loss) * waited * delta, delta)
            done = delta & (rng.random(delta.size) >= loss)  # delivered: the excursion ends
            if step == _MAX_CYCLE_STEPS:
                cut = ~done  # the rest counted as arriving at the next step
                censored += float(np.count_nonzero(cut))
                means[0] += (step + 1) * cut
                means[1] += (waited + quadratic_form) * cut
                done[:] = True
            finished[:, index[done]] = means[:, done]
            keep = ~done
            if not keep.any():
                break
            index, waited, moved = index[keep], waited[keep] + quadratic_form[keep], moved[:, keep]
            means = means[:, keep]
            e = moved + _kernels.apply(factor, rng.standard_normal((n, moved.shape[1])))
            step += 1
        tau, R, attempts = finished
        sums += tuple(float(value.sum()) for value in (tau, tau * tau, R, R * R, R * tau, attempts,
                                                       attempts * attempts, attempts * R, attempts * tau))
        count += size
        block += 1
        size = _next_block(budget, simulated, count)
    return sums, count, censored, simulated


def _cycle_steps(solution, loss: float) -> float:
    """The mean steps of a cycle of a solved law, from the Solution's stationary attempt
    rate (NaN when it has none): an attempt arrives with 1 - loss, so a cycle lasts
    1 / ((1 - loss) rate) steps (for voi_lossless on a lossy link, whose Solution is the
    lossless one's, about that or less: a lost attempt is tried again soon)."""
    rate = float(getattr(solution, "rate", math.nan))
    if not math.isfinite(rate) or rate <= 0:
        return math.nan
    return 1.0 / ((1 - loss) * rate)


def _threshold_cycles(model: Model, weight, families, grids, budget: float, parent, factor, loss=0.0):
    """Cycles of the laws "send when score >= eta" for every eta of ``grids``, in one batch.

    Blocks of excursions run until each threshold's cycles add up to ``budget`` steps
    (on a lossy link, the coins drawn but where they land: ``lossy_excursions``, with
    ``coins``); a threshold whose steps are
    reached leaves the later blocks, which then stop earlier. Each block is as large as
    the threshold with the fewest cycles left needs (``_next_block``). Returns per family the sums (5, K), counts (K,) and
    censored counts (K,).
    """
    sums = [np.zeros((9 if loss else 5, len(g))) for g in grids]
    counts = [np.zeros(len(g)) for g in grids]
    censored = [np.zeros(len(g)) for g in grids]
    active = [np.ones(len(g), dtype=bool) for g in grids]
    block = 0
    size = _first_block(budget)
    while any(a.any() for a in active):
        use = [f for f in range(len(grids)) if active[f].any()]
        block_sums, block_censored, _ = simulate_excursions(
            model, weight, [families[f] for f in use], [grids[f][active[f]] for f in use], size,
            seeds.generator(parent, block), factor, _MAX_CYCLE_STEPS, loss=loss, coins=True,
        )
        for row, f in enumerate(use):
            width = int(active[f].sum())
            sums[f][:, active[f]] += block_sums[row, :, :width]
            censored[f][active[f]] += block_censored[row, :width]
            counts[f][active[f]] += size
        active = [s[0] < budget for s in sums]
        block += 1
        # as large as the threshold with the fewest cycles left to go needs
        size = min((_next_block(budget, s[0, k], c[k]) for s, c, a in zip(sums, counts, active)
                    for k in np.flatnonzero(a)), default=0)
    return sums, counts, censored


def _periodic_cycle_variance(model: Model, weight, period: int) -> float:
    """Var R exactly, R = sum_{j=1}^{N-1} e_j'We_j over one cycle of the periodic law.

    e_j = sum_{i <= j} A^(j-i) xi_i is Gaussian, so Var R = 2 tr((W S)^2) with S the
    joint covariance of (e_1, ..., e_{N-1}) and W block-diagonal: Cov(e_j, e_k) =
    A^(j-k) Pi_k for j >= k, Pi_1 = Xi, Pi_{k+1} = A Pi_k A' + Xi.
    """
    n, waits = model.n, period - 1
    if waits == 0:
        return 0.0
    if n * waits > _EXACT_VARIANCE_STATES:
        return math.nan
    A, Xi = model.plant.A, model.Xi
    covariance = np.zeros((n * waits, n * waits))
    pi = Xi.copy()
    for k in range(waits):
        block = pi
        for j in range(k, waits):
            covariance[j * n:(j + 1) * n, k * n:(k + 1) * n] = block
            covariance[k * n:(k + 1) * n, j * n:(j + 1) * n] = block.T
            block = A @ block
        pi = A @ pi @ A.T + Xi
    weighted = np.kron(np.eye(waits), weight) @ covariance
    return float(2.0 * np.sum(weighted * weighted.T))


def law_at_best(policy: str, curves: Curves | None, theta_index: int, solution=None):
    """The policy spec (see ``laws``) of ``policy`` at its best parameter at theta index t.

    voi is its ``solution`` (voi_lossless its lossless one); greedy needs no curve; a
    searched law takes the best point of its curve.
    """
    if policy == "voi":
        return solution
    if policy == "voi_lossless":
        return ("voi_lossless", solution)
    if policy == "greedy":
        return "greedy"
    parameter = float(curves.best_param[curves.index(policy), theta_index])
    return (policy, int(parameter) if policy == "periodic" else parameter)


_SOLVED = ("voi", "voi_lossless")  # the laws given by a value-iteration Solution per theta


def _per_theta(name: str, solutions, count: int) -> dict:
    """{theta index: Solution} of a sequence (one per theta) or a mapping, or {} of None."""
    if solutions is None:
        return {}
    if isinstance(solutions, Mapping):
        return dict(solutions)
    solutions = list(solutions)
    if len(solutions) != count:
        raise ArgumentError(f"{name}: expected one per theta ({count}), got {len(solutions)}")
    return dict(enumerate(solutions))


def best_costs(
    problem: Problem,
    curves: Curves | None,
    *,
    trials: int,
    horizon: int,
    seed,
    solutions: Sequence | Mapping | None = None,
    lossless_solutions: Sequence | Mapping | None = None,
    policies: Sequence[str] | None = None,
    theta_indices: Sequence[int] | None = None,
    estimator: str = "renewal",
    thetas=None,
    chunk: int | None = None,
) -> BestCosts:
    """Evaluate every law at its best parameter (see the module docstring).

    A law's estimate at theta index t depends only on ``seed``, the law, t and the
    curves, never on which thetas are asked for in the same call, nor on which other
    policies, except that the threshold laws asked for (quadratic, norm_Ae, norm_e,
    greedy) share one batch of renewal cycles. So the work may be split across calls
    by theta, and voi and periodic apart from the rest (the sweep's tasks do).

    Parameters
    ----------
    problem : Problem
        The model, delay and loss (its theta is only the default of ``thetas``).
    curves : Curves or None
        From ``curves`` of the same delay and loss; its thetas and best parameters are
        used. None when no searched policy is asked for.
    trials, horizon : int
        The protocol's size: runs_from_zero runs it; renewal simulates
        ``RENEWAL_STEPS * trials * horizon`` steps per estimate and reports ``cost_std``
        for runs of ``horizon`` steps.
    seed : int or numpy.random.SeedSequence
    solutions : sequence or mapping of Solution, optional
        The value-iteration Solution per theta (a sequence with one per theta, or a
        mapping from theta index); adds the voi law.
    lossless_solutions : sequence or mapping of Solution, optional
        As ``solutions``, solved for the lossless link at theta / (1 - loss)
        (``solve(problem.lossless())``): the voi_lossless law, asked for by ``policies``.
    policies : sequence of str, optional
        The laws to evaluate. Default: the curves' families, greedy, and voi when
        ``solutions`` are given.
    theta_indices : sequence of int, optional
        The thetas to evaluate (default all); the others hold NaN.
    estimator : {"renewal", "runs_from_zero"}
    thetas : array_like, optional
        Only without curves. Default: the problem's theta.
    chunk : int, optional
        As in ``evaluate`` (runs_from_zero).

    Returns
    -------
    BestCosts
    """
    if estimator not in ESTIMATORS:
        raise ArgumentError(f"estimator: must be one of {ESTIMATORS}, got {estimator!r}")
    trials = check_count("trials", trials)
    horizon = check_count("horizon", horizon)
    root = seeds.root(seed)
    problem = check_problem(problem)
    if curves is not None and (curves.delay, curves.loss) != (problem.delay, problem.loss):
        raise ArgumentError(f"curves: computed for delay={curves.delay!r}, loss={curves.loss}; the "
                            f"problem has delay={problem.delay!r}, loss={problem.loss}")
    if curves is not None:
        thetas = curves.thetas
    thetas = check_thetas(problem.theta if thetas is None else thetas)
    model, delay = problem.model, problem.delay
    solutions = _per_theta("solutions", solutions, thetas.size)
    lossless_solutions = _per_theta("lossless_solutions", lossless_solutions, thetas.size)
    # voi_lossless's Solutions are the lossless link's at theta / (1 - loss) (laws.py)
    for name, given, scale, wanted_loss in (("solutions", solutions, 1.0, problem.loss),
                                            ("lossless_solutions", lossless_solutions, 1 / (1 - problem.loss), 0.0)):
        for t, solution in given.items():
            if not is_solution(solution):
                raise ArgumentError(f"{name}[{t}]: not a value-iteration Solution")
            solved_loss = getattr(solution, "loss", 0.0)
            if not math.isclose(solution.theta, thetas[t] * scale, rel_tol=1e-12) or solution.delay != delay or \
                    solved_loss != wanted_loss:
                raise ArgumentError(
                    f"{name}[{t}]: solved for theta={solution.theta}, delay={solution.delay!r}, loss={solved_loss}; "
                    f"expected theta={thetas[t] * scale}, delay={delay!r}, loss={wanted_loss}"
                )
    if policies is None:
        policies = tuple(curves.families if curves is not None else ()) + ("greedy",) + (
            ("voi",) if solutions else ())
    policies = tuple(policies)
    unknown = [p for p in policies if p not in LAWS]
    if unknown or len(set(policies)) != len(policies):
        raise ArgumentError(f"policies: must be distinct names from {LAWS}, got {policies!r}")
    for policy in policies:
        if policy not in _SOLVED + ("greedy",) and (curves is None or policy not in curves.families):
            raise ArgumentError(f"policies: {policy!r} has no search curve")
    indices = range(thetas.size) if theta_indices is None else [int(t) for t in theta_indices]
    solved = {"voi": ("solutions", solutions), "voi_lossless": ("lossless_solutions", lossless_solutions)}
    for policy in set(policies) & set(_SOLVED):
        name, given = solved[policy]
        missing = [t for t in indices if t not in given]
        if missing:
            raise ArgumentError(f"{name}: the {policy} law needs a Solution at theta indices {missing}")

    shape = (len(policies), thetas.size)
    fields = {name: np.full(shape, np.nan) for name in (
        "param", "search_cost", "cost", "cost_std", "cost_se", "rate", "regulation", "steps", "censored"
    )}
    laws = {}  # (p, t) -> the policy spec of ``evaluate``
    for p, policy in enumerate(policies):
        for t in indices:
            laws[p, t] = law_at_best(policy, curves, t, solved.get(policy, (None, {}))[1].get(t))
            if policy == "greedy":
                fields["param"][p, t] = thetas[t]
            elif policy not in _SOLVED:
                f = curves.index(policy)
                fields["param"][p, t] = curves.best_param[f, t]
                fields["search_cost"][p, t] = curves.best_cost[f, t]

    def store(p, t, cost, std, se, rate, regulation, steps, censored):
        for name, value in zip(("cost", "cost_std", "cost_se", "rate", "regulation", "steps", "censored"),
                               (cost, std, se, rate, regulation, steps, censored)):
            fields[name][p, t] = value

    if estimator == "runs_from_zero":
        for t in indices:
            theta_seed = seeds.child(root, seeds.BEST, t)
            for p in range(len(policies)):
                result = evaluate(problem.at(float(thetas[t])), laws[p, t], trials=trials, horizon=horizon,
                                  seed=theta_seed, chunk=chunk)
                store(p, t, result.cost, result.cost_std, result.cost_se, result.rate, result.regulation,
                      trials * horizon, 0.0)
    else:
        _renewal_costs(problem, curves, thetas, policies, laws, indices, trials, horizon, root, store)
    return BestCosts(
        policies=policies, thetas=thetas.copy(), estimator=estimator, trials=trials, horizon=horizon,
        delay=delay, seed=seeds.record(root), loss=problem.loss, **fields,
    )


def _renewal_costs(problem, curves, thetas, policies, laws, indices, trials, horizon, root, store):
    model, weight, loss = problem.model, problem.weight, problem.loss
    factor = _kernels.psd_sqrt(model.Xi)
    budget = RENEWAL_STEPS * trials * horizon

    def from_sums(p, t, sums, count, censored, theta, simulated=None):
        cost, rate, regulation, se = (float(np.ravel(value)[0]) for value in ratio_estimates(
            np.asarray(sums, dtype=float).reshape(-1, 1), count, np.array([theta])))
        length = float(sums[0])  # the cycles' (mean) lengths: what the se is per
        steps = length if simulated is None else simulated
        store(p, t, cost, se * math.sqrt(length / horizon), se, rate, regulation, steps, censored / count)

    # The threshold laws asked for (greedy too) share one batch of cycles over every
    # theta's threshold, whichever thetas are asked for (see best_costs).
    threshold = [(p, policy) for p, policy in enumerate(policies) if policy in FAMILIES or policy == "greedy"]
    if threshold:
        families, grids, places = [], [], []
        for p, policy in threshold:
            if policy == "greedy":
                family, every = "quadratic", thetas
            else:
                family, every = policy, curves.best_param[curves.index(policy)]
            grid, place = np.unique(every, return_inverse=True)
            families.append(family)
            grids.append(grid)
            places.append(place)
        sums, counts, censored = _threshold_cycles(
            model, weight, families, grids, budget, seeds.child(root, seeds.BEST_THRESHOLDS), factor, loss)
        for f, (p, _) in enumerate(threshold):
            for t in indices:
                k = places[f][t]
                from_sums(p, t, sums[f][:, k], counts[f][k], censored[f][k], float(thetas[t]))

    for p, policy in enumerate(policies):
        for t in indices:
            theta = float(thetas[t])
            if policy == "periodic":
                period = laws[p, t][1]
                cost, rate, regulation = periodic_curve(problem.at(theta), [period])
                # The cycle variance is exact without losses only.
                std = math.nan if loss else math.sqrt(
                    _periodic_cycle_variance(model, weight, period) / (period * horizon))
                store(p, t, float(cost[0]), std, 0.0, float(rate[0]), float(regulation[0]), 0.0, 0.0)
            elif policy in _SOLVED:
                law = resolve(laws[p, t], theta, loss)
                purpose = seeds.BEST_LAW if policy == "voi" else seeds.BEST_LOSSLESS_LAW
                length = _cycle_steps(laws[p, t] if policy == "voi" else laws[p, t][1], loss)
                sums, count, cut, simulated = _law_cycles(model, weight, law, budget,
                                                          seeds.child(root, purpose, t), factor, loss, length)
                from_sums(p, t, sums, count, cut, theta, simulated)
