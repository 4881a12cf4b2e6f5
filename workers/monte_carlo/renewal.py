"""The search curves: renewal estimates of the threshold families, beside the exact periodic cost.

Each transmission restarts e at xi, so the law "send when s(e) >= eta" runs in cycles:
J(eta) = (theta + E R(eta)) / E tau(eta), where tau is the cycle's length and R the
waiting cost gathered within it (docs/model.md section 6). Neither depends on theta, and
tau is the first passage of the running maximum of s over eta: one batch of
excursions (e from xi, never sending: ``workers.monte_carlo.excursions``) gives every
eta, every theta and every family. On a lossy link each excursion contributes its
attempts A too, and J = (theta E A + E R) / E tau.

The periodic family's curve is exact (``workers.monte_carlo.periodic``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from workers.errors import ArgumentError
from workers.model import Model
from workers.monte_carlo import _kernels, seeds
from workers.monte_carlo._checks import check_count, check_grid, check_thetas
from workers.monte_carlo.excursions import LOSSY_ROWS, simulate_excursions
from workers.monte_carlo.laws import FAMILIES, SEARCHED
from workers.monte_carlo.periodic import _periodic
from workers.problem import Problem, check_problem

__all__ = ["BLOCK", "Curves", "curves", "ratio_estimates"]

BLOCK = 16384
"""Excursions per random stream in ``curves``; part of what a seed means there."""

_PILOT_EXCURSIONS = 8192
_PILOT_POINTS = 600
_LOSSY_PILOT_POINTS = 120  # a lossy excursion costs per threshold and step: a coarser pilot
_PILOT_STOP_COST = 10.0  # pilot excursions stop once waiting has cost this many theta_max
_RANGE_MARGIN = 2.0  # the searched range spans the pilot's optima times/divided by this
_WIDEN = 4.0
_MAX_ROUNDS = 5
_FLAT_LEFT = 1e-4  # below this mean extra cycle length the left end already always sends
_CENSORED_EDGE = 0.01  # an upper edge this censored is as far as the cap allows


def ratio_estimates(sums: np.ndarray, count: int, thetas: np.ndarray):
    """Renewal-reward estimates from the excursion sums of one family, shape (5, K), or
    (LOSSY_ROWS, K) on a lossy link (with the attempts A per cycle).

    ``count`` is the number of excursions, one for all K thresholds or one each (K,).
    Returns cost, rate, regulation, se, each of shape (T, K).
    """
    if len(sums) == LOSSY_ROWS:
        return _lossy_ratio_estimates(sums, count, thetas)
    count = np.asarray(count, dtype=float)
    tau, tau2, R, R2, Rtau = sums / count
    rate = 1.0 / tau
    regulation = R / tau
    cost = thetas[:, None] * rate + regulation
    correction = np.where(count > 1, count / np.maximum(count - 1, 1), math.nan)
    var_tau = np.clip(tau2 - tau * tau, 0, None) * correction
    var_R = np.clip(R2 - R * R, 0, None) * correction
    cov = (Rtau - R * tau) * correction
    # Y = theta + R - J tau has mean zero; the delta method gives Var(J) = Var(Y) / (N E tau^2).
    var_Y = var_R + cost**2 * var_tau - 2 * cost * cov
    se = np.sqrt(np.clip(var_Y, 0, None) / count) / tau
    return cost, rate, regulation, se


def _lossy_ratio_estimates(sums: np.ndarray, count, thetas: np.ndarray):
    """``ratio_estimates`` with A attempts per cycle: J = (theta E A + E R) / E tau."""
    count = np.asarray(count, dtype=float)
    tau, tau2, R, R2, Rtau, A, A2, AR, Atau = sums / count
    rate = A / tau
    regulation = R / tau
    theta = thetas[:, None]
    cost = theta * rate + regulation
    correction = np.where(count > 1, count / np.maximum(count - 1, 1), math.nan)
    var_tau, var_R, var_A = (np.clip(second - first * first, 0, None) * correction
                             for second, first in ((tau2, tau), (R2, R), (A2, A)))
    cov_R_tau, cov_A_R, cov_A_tau = ((joint - x * y) * correction
                                     for joint, x, y in ((Rtau, R, tau), (AR, A, R), (Atau, A, tau)))
    # Y = theta A + R - J tau has mean zero; Var(J) = Var(Y) / (N E tau^2).
    var_Y = (var_R + theta**2 * var_A + cost**2 * var_tau + 2 * theta * cov_A_R - 2 * cost * cov_R_tau
             - 2 * cost * theta * cov_A_tau)
    se = np.sqrt(np.clip(var_Y, 0, None) / count) / tau
    return cost, rate, regulation, se


@dataclass(frozen=True)
class Curves:
    """The search curves of several laws over a range of thetas.

    Arrays are indexed (family, theta, k); k runs over the ``parameters`` points of the
    family's range, the same for every theta. (Fixed ``grids`` of different lengths are
    padded: param and the estimates NaN, cost inf.)

    Attributes
    ----------
    families : tuple of str, length F
    thetas : ndarray, shape (T,)
    param : ndarray, shape (F, T, K)
        eta for the threshold families, N for periodic.
    cost, rate, regulation : ndarray, shape (F, T, K)
        cost = theta * rate + regulation exactly.
    se : ndarray, shape (F, T, K)
        Standard error of cost (0 for the exact periodic curve).
    censored : ndarray, shape (F, T, K)
        Fraction of excursions that had not reached the threshold after ``max_steps``
        steps (counted as sending at step max_steps + 1: a bias downward where it is not 0).
    best : ndarray of int, shape (F, T)
        Index k of the lowest cost per (family, theta).
    excursions : int
        Excursions the renewal estimates rest on.
    max_steps : int
    delay : str
    seed : tuple
        (entropy, spawn_key) of the seed.
    rounds : int
        Ranges tried by the automatic choice (1 when every optimum lay inside the first).
    steps : int
        Excursion steps simulated in the final round.
    methods : tuple of str, length F
        "renewal" or "exact" per family.
    loss : float
        The link's drop probability; ``rate`` counts attempts.
    """

    families: tuple
    thetas: np.ndarray
    param: np.ndarray
    cost: np.ndarray
    rate: np.ndarray
    regulation: np.ndarray
    se: np.ndarray
    censored: np.ndarray
    best: np.ndarray
    excursions: int
    max_steps: int
    delay: str
    seed: tuple
    rounds: int
    steps: int
    methods: tuple
    loss: float = 0.0

    def index(self, family: str) -> int:
        """Position of ``family`` along the first axis."""
        try:
            return self.families.index(family)
        except ValueError:
            raise KeyError(f"family {family!r} not in {self.families}") from None

    def _at_best(self, array: np.ndarray) -> np.ndarray:
        return np.take_along_axis(array, self.best[..., None], axis=-1)[..., 0]

    @property
    def best_param(self) -> np.ndarray:
        """Best parameter, shape (F, T)."""
        return self._at_best(self.param)

    @property
    def best_cost(self) -> np.ndarray:
        """Cost at the best parameter on the curve, shape (F, T); biased low by the search."""
        return self._at_best(self.cost)


def _scale(model: Model, weight: np.ndarray, family: str) -> float:
    """The typical score of xi, the state right after a send."""
    Xi, A = model.Xi, model.plant.A
    value = {
        "quadratic": float(np.sum(weight * Xi)),
        "norm_Ae": math.sqrt(max(float(np.trace(A @ Xi @ A.T)), 0.0)),
        "norm_e": math.sqrt(max(float(np.trace(Xi)), 0.0)),
    }[family]
    return value if value > 0 else 1.0


def _pilot_ranges(model, weight, families, thetas, root, factor, max_steps, loss):
    """First ranges per family from a small wide run: the optima over theta, widened."""
    grids = []
    for family in families:
        scale = _scale(model, weight, family)
        span = (1e-4, 1e5) if family == "quadratic" else (1e-2, 10**2.5)
        grids.append(scale * np.geomspace(*span, _LOSSY_PILOT_POINTS if loss else _PILOT_POINTS))
    sums, censored, _ = simulate_excursions(
        model, weight, families, grids, _PILOT_EXCURSIONS, seeds.generator(root, seeds.PILOT, 0), factor,
        max_steps, stop_cost=_PILOT_STOP_COST * float(thetas.max()), loss=loss,
    )
    ranges = []
    for f, grid in enumerate(grids):
        cost = ratio_estimates(sums[f], _PILOT_EXCURSIONS, thetas)[0]
        # Thresholds the pilot cut short say little; keep them out of the search.
        usable = censored[f] <= 0.05 * _PILOT_EXCURSIONS
        cost = np.where(usable[None, :], cost, np.inf)
        best = grid[np.argmin(cost, axis=1)]
        ranges.append((float(best.min()) / _RANGE_MARGIN, float(best.max()) * _RANGE_MARGIN))
    return ranges


def _geometric(lo: float, hi: float, parameters: int) -> np.ndarray:
    if hi <= lo:
        hi = lo * 2.0
    return np.geomspace(lo, hi, parameters)


def _periods(longest: int, parameters: int) -> np.ndarray:
    """``parameters`` distinct periods from 1, about geometric up to ``longest``."""
    periods = np.round(np.geomspace(1, max(longest, parameters), parameters))
    for k in range(1, parameters):
        periods[k] = max(periods[k], periods[k - 1] + 1)
    return periods


def _renewal(model, weight, families, grids, thetas, root, factor, max_steps, excursions, target_rse,
             max_excursions, loss):
    """Accumulate blocks of excursions until the target is met (or the fixed count reached)."""
    blocks_sums, blocks_censored = [], []
    count = 0
    steps = 0
    if excursions is not None:
        goal = excursions
    else:
        goal = BLOCK
    while True:
        while count < goal:
            size = min(BLOCK, goal - count)
            block_index = len(blocks_sums)
            sums, censored, block_steps = simulate_excursions(
                model, weight, families, grids, size, seeds.generator(root, seeds.RENEWAL, block_index), factor,
                max_steps, loss=loss,
            )
            blocks_sums.append(sums)
            blocks_censored.append(censored)
            count += size
            steps += block_steps
        total_sums = blocks_sums[0].copy()
        total_censored = blocks_censored[0].copy()
        for sums, censored in zip(blocks_sums[1:], blocks_censored[1:]):
            total_sums += sums
            total_censored += censored
        estimates = [
            ratio_estimates(total_sums[f, :, : len(g)], count, thetas) for f, g in enumerate(grids)
        ]
        if excursions is not None:
            break
        worst = max(float(np.max(se / cost)) for cost, _, _, se in estimates)
        if worst <= target_rse or count >= max_excursions:
            break
        needed = count * (worst / target_rse) ** 2 * 1.05
        goal = min(max(math.ceil(needed / BLOCK) * BLOCK, count + BLOCK), max_excursions)
    return estimates, total_censored, count, steps


def curves(
    problem: Problem,
    thetas=None,
    families: Sequence[str] = SEARCHED,
    *,
    parameters: int = 100,
    seed,
    excursions: int | None = None,
    target_rse: float = 2e-3,
    max_excursions: int = 1 << 21,
    max_steps: int = 10_000,
    grids: Mapping[str, object] | None = None,
) -> Curves:
    """Search curves of the threshold families (renewal) and of periodic (exact).

    Each transmission restarts e at xi, so the law "send when s(e) >= eta" runs in
    cycles: J(eta) = (theta + E R(eta)) / E tau(eta), where tau is the first step at
    which the running maximum of s reaches eta and R is the waiting cost before it.
    One batch of excursions (e from xi, never sending) therefore gives every eta, every
    theta and every family at once, on the same random numbers.

    On a lossy link a cycle ends at a delivered attempt (see the module docstring).

    Parameters
    ----------
    problem : Problem
        The model, delay and loss.
    thetas : array_like, shape (T,)
        Prices of a transmission, each > 0. Default: the problem's theta.
    families : sequence of str
        Any of "quadratic", "norm_Ae", "norm_e" (renewal) and "periodic" (exact).
    parameters : int
        Points per curve (K).
    seed : int or numpy.random.SeedSequence
    excursions : int, optional
        Excursions to simulate. None: add blocks of ``BLOCK`` until every point's
        standard error is within ``target_rse`` of its cost, or ``max_excursions``.
    target_rse : float
        Relative standard error aimed at when ``excursions`` is None.
    max_excursions : int
    max_steps : int
        Excursions still short of a threshold after this many steps are censored.
    grids : mapping of family to array_like, optional
        Fixed increasing parameter values for some families (then K is their length and
        no automatic range is chosen for them). Otherwise each range is chosen
        automatically: a pilot run finds the optima over ``thetas``, and a range whose best
        point lands on an edge is widened and the curves redone.

    Returns
    -------
    Curves
    """
    problem = check_problem(problem)
    thetas = check_thetas(problem.theta if thetas is None else thetas)
    model, delay, loss = problem.model, problem.delay, problem.loss
    parameters = check_count("parameters", parameters, 2)
    max_steps = check_count("max_steps", max_steps)
    max_excursions = check_count("max_excursions", max_excursions)
    if excursions is not None:
        excursions = check_count("excursions", excursions, 2)
    if not (isinstance(target_rse, (int, float)) and target_rse > 0):
        raise ArgumentError(f"target_rse: must be > 0, got {target_rse!r}")
    families = tuple(families)
    unknown = [f for f in families if f not in SEARCHED]
    if not families or unknown or len(set(families)) != len(families):
        raise ArgumentError(
            f"families: must be distinct names from {SEARCHED}, got {families!r}"
        )
    grids = dict(grids or {})
    extra = set(grids) - set(families)
    if extra:
        raise ArgumentError(f"grids: families {sorted(extra)} are not in families")
    fixed = {family: check_grid(family, grid) for family, grid in grids.items()}
    root = seeds.root(seed)
    weight = problem.weight
    factor = _kernels.psd_sqrt(model.Xi)
    threshold = tuple(f for f in families if f in FAMILIES)
    auto = tuple(f for f in threshold if f not in fixed)

    ranges = {}
    if auto:
        for family, bounds in zip(auto, _pilot_ranges(
            model, weight, auto, thetas, root, factor, max_steps, loss
        )):
            ranges[family] = bounds
    longest = parameters

    rounds = 0
    results = {}
    steps = count = 0
    renew = bool(threshold)
    while True:
        rounds += 1
        family_grids = {f: fixed[f] if f in fixed else _geometric(*ranges[f], parameters) for f in threshold}
        if renew:
            estimates, censored, count, steps = _renewal(
                model, weight, threshold, [family_grids[f] for f in threshold], thetas, root, factor,
                max_steps, excursions, target_rse, max_excursions, loss,
            )
            for f, family in enumerate(threshold):
                K = len(family_grids[family])
                results[family] = (family_grids[family],) + estimates[f] + (censored[f, :K] / count,)
        if "periodic" in families:
            periods = fixed.get("periodic", _periods(longest, parameters))
            cost, rate, regulation = _periodic(model, weight, loss, thetas, periods)
            zeros = np.zeros_like(cost)
            results["periodic"] = (periods, cost, rate, regulation, zeros, zeros[0])

        widened = renew = False
        if rounds < _MAX_ROUNDS:
            for family in auto:
                grid, cost, _, _, _, censored_fraction = results[family]
                best = np.argmin(cost, axis=1)
                lo, hi = ranges[family]
                tau0 = 1.0 / results[family][2][0]  # mean cycle length at the lowest eta
                if np.any(best == 0) and tau0 - 1.0 > _FLAT_LEFT:
                    lo /= _WIDEN
                    widened = renew = True
                if np.any(best == len(grid) - 1) and censored_fraction[-1] < _CENSORED_EDGE:
                    hi *= _WIDEN
                    widened = renew = True
                ranges[family] = (lo, hi)
            if "periodic" in families and "periodic" not in fixed:
                best = np.argmin(results["periodic"][1], axis=1)
                if np.any(best == len(results["periodic"][0]) - 1):
                    longest = int(longest * _WIDEN)
                    widened = True
        if not widened:
            break

    K = max(len(results[f][0]) for f in families)

    def stack(position, fill):
        out = np.full((len(families), thetas.size, K), fill, dtype=float)
        for f, family in enumerate(families):
            value = results[family][position]
            width = value.shape[-1]
            out[f, :, :width] = np.broadcast_to(value, (thetas.size, width))
        return out

    cost = stack(1, np.inf)
    return Curves(
        families=families, thetas=thetas, param=stack(0, np.nan), cost=cost, rate=stack(2, np.nan),
        regulation=stack(3, np.nan), se=stack(4, np.nan), censored=stack(5, np.nan),
        best=np.argmin(cost, axis=2), excursions=count, max_steps=max_steps, delay=delay,
        seed=seeds.record(root), rounds=rounds, steps=steps,
        methods=tuple("exact" if f == "periodic" else "renewal" for f in families), loss=loss,
    )


