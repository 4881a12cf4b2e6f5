"""The joint law of one slot at work: simulated on the channel's common random numbers,
beside round robin's exact cost, and a sweep's joint channel variables.

``simulate_joint`` runs the law of ``solve_joint`` (``workers.joint.solve``) on the
schedulers' xi and drop coins, trial by trial, so each scheduler's gap to it is a
``paired`` difference; ``round_robin_regulation`` is round robin's exact cost on one
slot; ``joint_values`` is what a sweep's channel task stores (docs/model.md section 12).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import scipy.linalg

from workers.errors import ArgumentError
from workers.joint.solve import JointError, JointSolution, _check_problems, solve_joint
from workers.problem import Problem
from workers.stopping import checkpoint

__all__ = ["JointRuns", "simulate_joint", "joint_values", "paired", "round_robin_regulation"]


@dataclass(frozen=True)
class JointRuns:
    """The joint law simulated on the channel's common random numbers (``channel.schedules``).

    Attributes
    ----------
    cost, cost_se : float
        Total regulation (the loops' average (1 - delta gamma) e_i'W_i e_i, summed) and its
        standard error over trials.
    rates : ndarray, shape (2,)
        Each loop's attempt rate.
    per_trial : ndarray, shape (trials,)
        Each trial's total regulation: trial t saw the same xi and drop coins as trial t
        of every channel scheduler with the same seed and horizon (paired comparisons).
    trials, horizon : int
    seed : tuple
    """

    cost: float
    cost_se: float
    rates: np.ndarray
    per_trial: np.ndarray
    trials: int
    horizon: int
    seed: tuple
    method: str = ("joint time-domain runs from e = 0 under the joint law, on the channel's seed streams "
                   "(each loop's xi and drop coins as for every channel scheduler)")


def simulate_joint(solution: JointSolution, problems: Sequence[Problem], *, trials: int, horizon: int,
                   seed) -> JointRuns:
    """Simulate the joint law from e = 0 on the channel's common random numbers.

    Loop i's xi and drop coins at step k of trial t are the channel's
    (``seeds.CHANNEL``, loop i, trial t): the draws of ``workers.channel.schedules`` with
    the same seed and horizon, so ``per_trial`` pairs with its ``per_trial`` (``paired``).
    Each step the law's loop attempts (nobody where it says 0); a lost packet resets nothing.
    """
    from workers.monte_carlo import _kernels, seeds
    from workers.monte_carlo._checks import check_count
    from workers.monte_carlo.time_domain import lost_coins, standard_noise

    problems = _check_problems(problems)
    if tuple(p.n for p in problems) != tuple(solution.sizes) or tuple(p.loss for p in problems) != solution.losses:
        raise ArgumentError("problems: must be the two loops the joint solution was solved for")
    trials, horizon = check_count("trials", trials), check_count("horizon", horizon)
    root = seeds.child(seeds.root(seed), seeds.CHANNEL)
    factors = [_kernels.psd_sqrt(p.model.Xi) for p in problems]
    per_trial = np.empty(trials)
    attempts = np.zeros(2)
    chunk = max(1, (1 << 23) // (horizon * sum(p.n for p in problems)))
    for start in range(0, trials, chunk):
        block = range(start, min(start + chunk, trials))
        width = len(block)
        draws = [np.ascontiguousarray(standard_noise(root, loop, block, horizon, p.n).transpose(1, 2, 0))
                 for loop, p in enumerate(problems)]  # (horizon, n, trials)
        coins = [lost_coins(root, loop, block, horizon, p.loss) for loop, p in enumerate(problems)]
        e = [np.zeros((p.n, width)) for p in problems]
        waited = np.zeros(width)
        for k in range(horizon):
            if k % 256 == 0:
                checkpoint()
            action = solution.policy(e[0].T, e[1].T)
            for loop, p in enumerate(problems):
                quadratic = _kernels.quadratic(e[loop], p.weight)
                attempt = action == loop + 1
                delivered = attempt if coins[loop] is None else attempt & ~coins[loop][:, k]
                attempts[loop] += attempt.sum()
                waited += np.where(delivered, 0.0, quadratic)
                xi = _kernels.apply(factors[loop], draws[loop][k])
                moved = _kernels.apply(p.model.plant.A, e[loop]) + xi
                np.copyto(moved, xi, where=delivered)
                e[loop] = moved
        per_trial[block.start:block.stop] = waited / horizon
    cost_se = float(per_trial.std(ddof=1) / math.sqrt(trials)) if trials > 1 else math.nan
    return JointRuns(cost=float(per_trial.mean()), cost_se=cost_se, rates=attempts / (trials * horizon),
                     per_trial=per_trial, trials=trials, horizon=horizon, seed=seeds.record(seeds.root(seed)))


def paired(first: np.ndarray, second: np.ndarray) -> tuple:
    """(mean, standard error) of the paired difference first - second over trials."""
    difference = np.asarray(first, dtype=float) - np.asarray(second, dtype=float)
    se = float(difference.std(ddof=1) / math.sqrt(len(difference))) if len(difference) > 1 else math.nan
    return float(difference.mean()), se


def round_robin_regulation(problems: Sequence[Problem]) -> float:
    """The exact stationary regulation of round robin on one slot: the loops send in turn.

    Each loop attempts every N-th step. Over its period of N steps the covariance P of e
    follows P -> A P A' + Xi on a waiting step and P -> q (A P A' + Xi) + (1 - q) Xi on
    its send step (delivered with 1 - q, e reset to xi), paying tr(W P) on a waiting step
    and q tr(W P) on the send step. The period map is P -> q A^N P A^N' + C, a discrete
    Lyapunov equation for the covariance P at the send step; the cost is the period's mean.
    """
    problems = tuple(problems)
    count = len(problems)
    total = 0.0
    for p in problems:
        A, Xi, W, q = p.model.plant.A, p.model.Xi, p.weight, p.loss
        # the covariance at the send step: the constant part of the period map, from P = 0
        P = np.zeros_like(Xi)
        P = q * (A @ P @ A.T) + Xi  # after the send step (P = 0 before: its constant part)
        for _ in range(count - 1):
            P = A @ P @ A.T + Xi
        power = np.linalg.matrix_power(A, count)
        P_send = scipy.linalg.solve_discrete_lyapunov(math.sqrt(q) * power, P) if q else P
        # the period's costs from P_send
        cost = q * float(np.trace(W @ P_send))
        P = q * (A @ P_send @ A.T) + Xi
        for _ in range(count - 1):
            cost += float(np.trace(W @ P))
            P = A @ P @ A.T + Xi
        total += cost / count
    return total


def joint_values(problems: Sequence[Problem], *, trials: int, horizon: int, seed) -> dict:
    """The joint channel variables of a sweep (docs/dataset.md: ``channel_joint*``).

    The joint optimum of one slot (theta = 0: the slot is free and used every step, as by
    every channel scheduler), and its law simulated on the channel's common random
    numbers (``simulate_joint``, the same trials, horizon and seed as the schedulers).

    Returns
    -------
    dict of 0-d ndarray
        channel_joint (J_joint), channel_joint_cost and channel_joint_se.
    """
    problems = _check_problems(problems)
    solution = solve_joint(problems, 0.0)
    if not solution.converged:
        raise JointError(f"the joint value iteration did not converge in {solution.iterations} iterations "
                         f"(span {solution.J_high - solution.J_low:.3g})")
    runs = simulate_joint(solution, problems, trials=trials, horizon=horizon, seed=seed)
    return {"channel_joint": np.array(solution.J), "channel_joint_cost": np.array(runs.cost),
            "channel_joint_se": np.array(runs.cost_se)}
