"""The periodic law's exact cost: attempt every N-th step, whatever e is.

The cost is in closed form from the covariances of e between slots (docs/model.md
section 6): nothing is simulated. ``curves`` (``workers.monte_carlo.renewal``) draws
the periodic family's curve with it, beside the renewal estimates of the threshold
families.
"""
from __future__ import annotations

import math

import numpy as np
import scipy.linalg

from workers.errors import ArgumentError
from workers.model import Model
from workers.problem import Problem, check_problem

__all__ = ["periodic_curve"]


def periodic_curve(problem: Problem, periods):
    """The exact average cost of attempting every N-th step.

    J(N) = (theta + sum_{j=1}^{N-1} tr(W Pi_j)) / N, Pi_1 = Xi, Pi_{j+1} = A Pi_j A' + Xi.
    On a lossy link a lost slot waits for the next one, so a cycle lasts G N steps, G
    ~ Geometric(1 - loss), and the regulation adds (1 - loss) tr(Omega X) / N, with
    Omega = sum_{i<N} A'^i W A^i and X = loss A^N X A'^N + loss Pi_N / (1 - loss) (the
    discounted covariances at the slots); infinite when loss * rho(A)^(2N) >= 1.

    Parameters
    ----------
    problem : Problem
    periods : array_like of int, shape (K,)
        Each N >= 1.

    Returns
    -------
    cost, rate, regulation : ndarray, shape (K,)
        cost = theta * rate + regulation, rate = 1/N (attempts).
    """
    problem = check_problem(problem)
    return _periodic(problem.model, problem.weight, problem.loss, problem.theta, periods)


def _periodic(model: Model, weight: np.ndarray, loss: float, theta, periods):
    periods = np.asarray(periods)
    if periods.ndim != 1 or periods.size == 0 or np.any(periods < 1) or np.any(periods != np.round(periods)):
        raise ArgumentError(f"periods: must be a 1-D array of integers >= 1, got {periods!r}")
    periods = periods.astype(np.int64)
    scalar = np.ndim(theta) == 0
    thetas = np.atleast_1d(np.asarray(theta, dtype=float))
    A, Xi = model.plant.A, model.Xi
    longest = int(periods.max())
    # waiting[N] = sum_{j=1}^{N-1} tr(W Pi_j)
    waiting = np.zeros(longest + 1)
    covariance = Xi.copy()
    for N in range(2, longest + 1):
        waiting[N] = waiting[N - 1] + float(np.sum(weight * covariance))
        covariance = A @ covariance @ A.T + Xi
    rate = np.broadcast_to(1.0 / periods, (thetas.size, periods.size))
    cycle = waiting[periods]
    if loss:
        cycle = cycle + np.array([(1 - loss) * _lost_slots_cost(A, Xi, weight, loss, int(N)) for N in periods])
    regulation = np.broadcast_to(cycle / periods, (thetas.size, periods.size))
    cost = thetas[:, None] * rate + regulation
    if scalar:
        return cost[0], rate[0].copy(), regulation[0].copy()
    return cost, rate.copy(), regulation.copy()



def _lost_slots_cost(A, Xi, weight, loss: float, period: int) -> float:
    """tr(Omega X): the expected waiting cost after lost slots, per (1 - loss) cycles
    (see ``periodic_curve``); inf when loss * rho(A^N)^2 >= 1."""
    power = np.linalg.matrix_power(A, period)
    if loss * float(np.max(np.abs(np.linalg.eigvals(power)))) ** 2 >= 1:
        return math.inf
    omega = np.zeros_like(weight)
    at_slot = np.zeros_like(Xi)  # Pi_N
    step = np.eye(A.shape[0])
    for _ in range(period):
        omega += step.T @ weight @ step
        at_slot = A @ at_slot @ A.T + Xi
        step = A @ step
    discounted = scipy.linalg.solve_discrete_lyapunov(math.sqrt(loss) * power, loss * at_slot / (1 - loss))
    return float(np.sum(omega * discounted))
