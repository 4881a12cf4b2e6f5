"""Sweeps by rate: each system's price at a target rate, and every law at that rate (docs/model.md section 11).

A sweep by rate gives target attempt rates r in (0, 1] in place of prices. For each
system and target:

* **The price.** theta(r) solves rate(theta) = r, the optimal law's attempt rate
  (``Solution.rate``), by the channel's root finder on fresh solves
  (``workers.channel.BudgetSolver`` with one loop: a bracket in log theta, Illinois
  false position). Where the rate jumps, the bracket closes on the jump and the two
  laws at its ends are mixed with the weight that meets r, as the channel does: the
  mixture's rate meets r within ``RATE_TOL`` (1e-8) whether the rate is continuous or
  stepwise. ``PriceFinder`` keeps the last bracket's two solves and starts the next
  target from them and from a guess read off the targets met so far (warm starts from
  the neighbour: the cells of a block are met in increasing order).
* **Every law at the same rate.** A threshold law's rate does not depend on theta, so
  its parameter at r is read from its renewal curve (the rate is monotone in the
  threshold on the curve's shared excursions: the log parameter is interpolated
  linearly in the log rate between the two points that bracket r) and refined: a
  second curve of ``REFINE_POINTS`` thresholds around those two points, on excursions
  of its own (as many steps as a law's final estimate), is read the same way. ``rate_curves`` chooses the curves'
  ranges from a pilot so that they span the targets. Periodic attempts every N-th
  step, at the rate 1/N: its N is the one whose rate is nearest r (it meets r only
  where 1/r is an integer). Greedy ("send when e'We >= theta'") at the rate r is the
  quadratic law at r, its theta' the quadratic threshold.

Such a cell's theta is the price its root finding closed on, so it depends on the
bracket it started from (within the rate's tolerance): a cell's values are the same
however the work is split only to that tolerance, not bit for bit.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from workers.channel import RATE_TOL, BudgetSolution, BudgetSolver, UnreachableBudget
from workers.monte_carlo import Curves, curves, seeds
from workers.monte_carlo.laws import FAMILIES
from workers.problem import Problem

__all__ = ["PriceFinder", "rate_curves", "params_at_rates", "at_rate", "always_send", "PILOT_EXCURSIONS",
           "MIN_EXCURSIONS", "REFINE_POINTS"]

PILOT_EXCURSIONS = 1024
"""Excursions of the pilot that finds the thresholds spanning the targets (its rates are
read with a margin of ``_MARGIN``, so a few percent of error is harmless)."""

PILOT_POINTS = 61
"""Thresholds of the pilot over its span (six a decade of a quadratic threshold)."""

_PILOT_CHUNK = 8

MIN_EXCURSIONS = 4096
"""Excursions of a curve at least; else as many cycles as ``steps`` holds at its lowest rate."""

REFINE_POINTS = 17
"""Thresholds of a refinement curve, between the two curve points that bracket a target."""

_MARGIN = 1.5  # the curves span the targets' rates times/divided by this
_OVERSHOOT = 1.25  # the secant's step, stretched so that it passes the root
_FALLBACK_ELASTICITY = -0.4  # d log rate / d log theta, guessed before two targets are met


class PriceFinder:
    """theta(r) of one system for a sequence of targets, each warm-started from the last.

    Parameters
    ----------
    problem : Problem
        The system's problem (its theta is not used).
    solver_options : dict
        Keyword arguments of ``workers.value_iteration.solve``.
    """

    def __init__(self, problem: Problem, solver_options: dict | None = None):
        self.problem = problem
        self.solver = BudgetSolver([problem], solver_options)
        self.met: list[tuple[float, float]] = []  # (rate, theta) of the targets met so far
        self.bracket: tuple[float, float] | None = None  # the last target's (theta_low, theta_high)

    @property
    def solves(self) -> int:
        return self.solver.solves

    def _guess(self, rate: float) -> float | None:
        """A price near theta(rate), read off the targets met so far (log-log)."""
        if not self.met:
            return None
        near = sorted(self.met, key=lambda point: abs(math.log(point[0] / rate)))[:2]
        (r0, t0) = near[0]
        elasticity = _FALLBACK_ELASTICITY
        if len(near) == 2 and near[1][0] != r0 and near[1][1] != t0:
            (r1, t1) = near[1]
            elasticity = min(-0.05, math.log(r1 / r0) / math.log(t1 / t0))
        return t0 * math.exp(math.log(rate / r0) / elasticity)

    def _past(self, rate: float, guess: float, missed: float) -> float | None:
        """A price a little past theta(rate) from ``guess`` (whose rate is ``missed``): the
        secant in log rate against log theta through the guess and the nearest target met,
        its step stretched by ``_OVERSHOOT`` so that the two prices bracket the root."""
        (r0, t0) = min(self.met, key=lambda point: abs(math.log(point[0] / rate)))
        if missed <= 0 or r0 == missed or t0 == guess:
            return None
        elasticity = math.log(missed / r0) / math.log(guess / t0)
        if not elasticity < 0:
            return None
        return guess * math.exp(_OVERSHOOT * math.log(rate / missed) / elasticity)

    def solve(self, rate: float) -> BudgetSolution:
        """The price that meets ``rate`` (``BudgetSolution`` of one loop: ``theta``,
        ``rates[0]`` the (mixed) rate, ``regulations[0]``, ``J[0]``, ``solutions[0]`` the
        solution at ``theta``; at rate 1, theta = 0 and no solution)."""
        guess = None if rate >= 1 else self._guess(rate)
        if guess is not None:
            guess = min(guess, self.solver.ceiling)
            # one solve near the root, then one past it by the secant (log-log) through the
            # guess and the nearest target met: the bracket the root finding starts from is
            # then a fraction of the step, and its false position ends in a solve or two
            missed = self.solver.total_rate(guess)
            if abs(missed - rate) > RATE_TOL:
                second = self._past(rate, guess, missed)
                if second is not None:
                    self.solver.solutions(min(second, self.solver.ceiling))
        try:
            found = self.solver.solve(rate)
        except UnreachableBudget as error:
            raise UnreachableBudget(rate, error.rate, error.ceiling, field="rate") from None
        if found.solutions is not None:
            self.met.append((rate, found.theta))
            low, high = self.bracket = self.solver.price(rate)  # cached: no new solve
            # keep the solves at the bracket's ends only, to start the next target from
            self.solver._solved = {theta: self.solver._solved[theta] for theta in {low, high}}
        return found


def _pilot_range(problem: Problem, family: str, rates: np.ndarray, seed) -> tuple[float, float]:
    """Thresholds of ``family`` whose rates span the targets (with a margin), from a wide pilot."""
    scale = {"quadratic": float(np.sum(problem.weight * problem.model.Xi)),
             "norm_Ae": math.sqrt(max(float(np.trace(problem.model.plant.A @ problem.model.Xi
                                                     @ problem.model.plant.A.T)), 0.0)),
             "norm_e": math.sqrt(max(float(np.trace(problem.model.Xi)), 0.0))}[family] or 1.0
    span = (1e-4, 1e6) if family == "quadratic" else (1e-2, 1e3)
    grid = scale * np.geomspace(*span, PILOT_POINTS)
    # excursions longer than a few times the longest cycle asked for say nothing here
    longest = min(10_000, int(math.ceil(8 * _MARGIN / float(rates.min()))))
    high_rate, low_rate = min(1.0, float(rates.max()) * _MARGIN), float(rates.min()) / _MARGIN
    # in increasing thresholds, a chunk at a time, until one rate is below the lowest target's:
    # the thresholds past it (the costliest, whose excursions run to the cap) are not simulated
    rate = np.full(grid.size, np.nan)
    for start in range(0, grid.size, _PILOT_CHUNK):
        chunk = slice(start, start + _PILOT_CHUNK)
        pilot = curves(problem, [1.0], (family,), grids={family: grid[chunk]}, excursions=PILOT_EXCURSIONS,
                       max_steps=longest, seed=seeds.child(seed, start))
        rate[chunk] = pilot.rate[0, 0]
        if np.any(rate[chunk] <= low_rate):
            break
    above = np.flatnonzero(rate >= high_rate)
    below = np.flatnonzero(rate <= low_rate)
    lo = grid[above[-1]] if above.size else grid[0]
    hi = grid[below[0]] if below.size else grid[-1]
    return float(lo), float(max(hi, lo * 2))


def _excursions(steps: float, rate: float) -> int:
    return max(MIN_EXCURSIONS, int(math.ceil(steps * rate)))


def rate_curves(problem: Problem, rates, families, *, parameters: int, steps: float, seed) -> Curves:
    """Search curves of ``families`` whose rates span the target ``rates`` (at theta 1:
    only their rates and regulations are read, which do not depend on theta), on
    excursions of about ``steps`` steps at the lowest target."""
    rates = np.asarray(rates, dtype=float)
    families = tuple(families)
    grids = {}
    for f, family in enumerate(families):
        if family in FAMILIES:
            lo, hi = _pilot_range(problem, family, rates, seeds.child(seeds.root(seed), 9, f))
            grids[family] = np.geomspace(lo, hi, parameters)
        else:  # periodic: every period from 1 to past the longest asked for
            longest = max(int(math.ceil(_MARGIN / float(rates.min()))), parameters)
            grids[family] = np.unique(np.round(np.geomspace(1, longest, parameters)))
    return curves(problem, [1.0], families, grids=grids, excursions=_excursions(steps, float(rates.min())),
                  seed=seed)


def _read(param: np.ndarray, rate: np.ndarray, target: float) -> tuple[float, int]:
    """The parameter at which the curve's rate is ``target`` (log-log interpolation
    between the two points that bracket it, the rate falling along the curve), and the
    index k of the bracket's upper-rate point (param[k] <= the result <= param[k + 1]).
    ``param`` and ``rate`` are finite, rate > 0."""
    # the rate falls as the threshold grows: the first point at or below the target
    k = int(np.searchsorted(-rate, -target, side="left"))
    if k == 0:
        return float(param[0]), 0
    if k >= rate.size:
        return float(param[-1]), rate.size - 1
    upper, lower = k - 1, k
    if rate[upper] == rate[lower]:
        return float(param[upper]), upper
    w = math.log(rate[upper] / target) / math.log(rate[upper] / rate[lower])
    return float(math.exp((1 - w) * math.log(param[upper]) + w * math.log(param[lower]))), upper


def _period(rate: float) -> float:
    """The period N >= 1 whose rate 1/N is nearest ``rate`` (of floor and ceil of 1/rate)."""
    below = max(1, math.floor(1 / rate))
    return float(min((below, below + 1), key=lambda period: abs(1 / period - rate)))


def params_at_rates(problem: Problem, search: Curves, rates, *, steps: float, seed) -> dict:
    """Each family's parameter at each target rate: {family: array (T,)} (see the module
    docstring); ``search`` from ``rate_curves``; each refinement on about ``steps`` steps."""
    rates = np.asarray(rates, dtype=float)
    found = {}
    for f, family in enumerate(search.families):
        param, rate = search.param[f, 0], search.rate[f, 0]
        if family not in FAMILIES:  # periodic: the period N whose rate 1/N is nearest, on its curve or not
            found[family] = np.array([_period(r) for r in rates])
            continue
        usable = np.isfinite(param) & np.isfinite(rate) & (rate > 0)
        param, rate = param[usable], rate[usable]
        values = np.empty(rates.size)
        for t, target in enumerate(rates):
            first, k = _read(param, rate, target)
            # one point more on each side: the curve's own noise may misplace the bracket
            lo, hi = param[max(k - 1, 0)], param[min(k + 2, param.size - 1)]
            if target >= 1 or hi <= lo:
                values[t] = first
                continue
            fine = curves(problem, [1.0], (family,), grids={family: np.geomspace(lo, hi, REFINE_POINTS)},
                          excursions=_excursions(steps, target), seed=seeds.child(seeds.root(seed), f, t))
            values[t] = _read(fine.param[0, 0], fine.rate[0, 0], target)[0]
        found[family] = values
    return found


def at_rate(search: Curves, params: dict, rate_index: int, theta: float) -> Curves:
    """``search`` reduced to one point per family, its parameter at target ``rate_index``,
    at the price ``theta``: what ``best_costs`` and ``law_at_best`` read as the best point."""
    F = len(search.families)
    param = np.array([params[family][rate_index] for family in search.families])[:, None, None]
    nan = np.full((F, 1, 1), np.nan)
    return dataclasses.replace(
        search, thetas=np.array([theta]), param=param, cost=nan, rate=nan.copy(), regulation=nan.copy(),
        se=nan.copy(), censored=nan.copy(), best=np.zeros((F, 1), dtype=int))
