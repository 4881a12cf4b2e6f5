"""Every law at the best parameter its search curve found, on numbers independent of the search."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from workers.errors import ArgumentError
from workers.model import Model
from workers.monte_carlo import seeds
from workers.monte_carlo.laws import is_solution
from workers.monte_carlo.renewal import Curves
from workers.monte_carlo.time_domain import evaluate

__all__ = ["BestCosts", "best_costs"]


@dataclass(frozen=True)
class BestCosts:
    """The time-domain cost of every law at its best parameter, per theta.

    Arrays are indexed (policy, theta).

    Attributes
    ----------
    policies : tuple of str, length P
        The searched families of the curves, then "greedy", then "voi" when solutions
        were given.
    thetas : ndarray, shape (T,)
    param : ndarray, shape (P, T)
        The best parameter found by the search; theta for greedy, NaN for voi.
    search_cost : ndarray, shape (P, T)
        The curve's cost at that parameter (biased low by the search); NaN for greedy
        and voi.
    cost, cost_std, cost_se, rate, regulation : ndarray, shape (P, T)
        As in ``Evaluation``, on random numbers independent of the search.
    trials, horizon : int
    delay : str
    seed : tuple
        (entropy, spawn_key); theta index t runs on the child key (5, t), shared by all
        policies at that theta so that their differences are sharp.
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
    trials: int
    horizon: int
    delay: str
    seed: tuple

    def index(self, policy: str) -> int:
        try:
            return self.policies.index(policy)
        except ValueError:
            raise KeyError(f"policy {policy!r} not in {self.policies}") from None


def best_costs(
    model: Model,
    curves: Curves,
    *,
    trials: int,
    horizon: int,
    seed,
    solutions: Sequence | None = None,
    chunk: int | None = None,
) -> BestCosts:
    """Evaluate every law at its best parameter with the time-domain protocol.

    The search picks the lowest point of a noisy curve, so the curve's own value there is
    biased low; this evaluation uses streams independent of the search (different
    spawn keys), so the reported cost carries no selection bias.

    Parameters
    ----------
    model : Model
    curves : Curves
        From ``curves``; its families, thetas and delay are used.
    trials, horizon : int
        The protocol, as in ``evaluate``.
    seed : int or numpy.random.SeedSequence
    solutions : sequence of Solution, optional
        One value-iteration Solution per theta of ``curves`` (same theta and delay);
        adds the voi law.
    chunk : int, optional
        As in ``evaluate``.

    Returns
    -------
    BestCosts
    """
    root = seeds.root(seed)
    thetas = curves.thetas
    if solutions is not None:
        solutions = list(solutions)
        if len(solutions) != thetas.size:
            raise ArgumentError(f"solutions: expected one per theta ({thetas.size}), got {len(solutions)}")
        for t, solution in enumerate(solutions):
            if not is_solution(solution):
                raise ArgumentError(f"solutions[{t}]: not a value-iteration Solution")
            if not math.isclose(solution.theta, thetas[t], rel_tol=1e-12) or solution.delay != curves.delay:
                raise ArgumentError(
                    f"solutions[{t}]: solved for theta={solution.theta}, delay={solution.delay!r}; "
                    f"the curves have theta={thetas[t]}, delay={curves.delay!r}"
                )
    policies = tuple(curves.families) + ("greedy",) + (("voi",) if solutions is not None else ())
    shape = (len(policies), thetas.size)
    fields = {name: np.full(shape, np.nan) for name in (
        "param", "search_cost", "cost", "cost_std", "cost_se", "rate", "regulation"
    )}
    best_param, best_cost = curves.best_param, curves.best_cost
    for t, theta in enumerate(thetas):
        theta_seed = seeds.child(root, seeds.BEST, t)
        for p, policy in enumerate(policies):
            if policy in curves.families:
                f = curves.index(policy)
                spec = (policy, best_param[f, t])
                fields["param"][p, t] = best_param[f, t]
                fields["search_cost"][p, t] = best_cost[f, t]
            elif policy == "greedy":
                spec = "greedy"
                fields["param"][p, t] = theta
            else:
                spec = solutions[t]
            result = evaluate(
                model, float(theta), spec, trials=trials, horizon=horizon, seed=theta_seed,
                delay=curves.delay, chunk=chunk,
            )
            for name in ("cost", "cost_std", "cost_se", "rate", "regulation"):
                fields[name][p, t] = getattr(result, name)
    return BestCosts(
        policies=policies, thetas=thetas.copy(), trials=int(trials), horizon=int(horizon),
        delay=curves.delay, seed=seeds.record(root), **fields,
    )


