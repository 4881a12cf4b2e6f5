"""The paper's time-domain protocol: ``trials`` independent runs of ``horizon`` steps from e = 0."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from workers.model import Model
from workers.monte_carlo import _kernels, seeds
from workers.monte_carlo._checks import check_count
from workers.monte_carlo.laws import Law, decide, resolve
from workers.problem import Problem, check_problem
from workers.stopping import checkpoint

__all__ = ["Evaluation", "evaluate"]

_MEMORY_FLOATS = 1 << 22  # noise draws per chunk of trials (32 MB, twice that with their copy)


@dataclass(frozen=True)
class Evaluation:
    """The time-domain Monte Carlo estimate of one law at one theta.

    Attributes
    ----------
    cost : float
        J, the average cost per step; exactly ``theta * rate + regulation``.
    cost_std : float
        Standard deviation over trials of each trial's average cost (the paper's band).
    cost_se : float
        Standard error of ``cost``: ``cost_std / sqrt(trials)``.
    rate : float
        Average of delta: attempts, on a lossy link.
    regulation : float
        Average of (1 - delta gamma) e'We (gamma = 0 for a lost attempt).
    theta : float
    policy : str
        The law's name ("voi", "quadratic", ..., or the callable's name).
    parameter : float or None
        eta, N or theta (greedy); None for voi and callables.
    delay : str
    trials, horizon : int
    seed : tuple
        (entropy, spawn_key) of the seed the trials' streams were derived from.
    loss : float
    method : str
    """

    cost: float
    cost_std: float
    cost_se: float
    rate: float
    regulation: float
    theta: float
    policy: str
    parameter: float | None
    delay: str
    trials: int
    horizon: int
    seed: tuple
    loss: float = 0.0
    method: str = "time domain: independent runs from e = 0, one random stream per trial"


def standard_noise(root, purpose: int, trials: Sequence[int], horizon: int, n: int) -> np.ndarray:
    """Standard normal draws for the given trials, shape (len(trials), horizon, n)."""
    standard = np.empty((len(trials), horizon, n))
    for row, trial in enumerate(trials):
        seeds.generator(root, purpose, trial).standard_normal(out=standard[row])
    return standard


def lost_coins(root, purpose: int, trials: Sequence[int], steps: int, loss: float):
    """Whether each step's attempt would be lost, shape (len(trials), steps); None without
    losses. The coins come from streams of their own (``seeds.DROPS``), one per trial."""
    if not loss:
        return None
    return np.stack([seeds.generator(root, seeds.DROPS, purpose, trial).random(steps) < loss
                     for trial in trials])


def run_mismatch(model: Model, weight, law: Law, factor: np.ndarray, standard: np.ndarray, lost=None):
    """Simulate e from 0 under ``law``; returns per-trial (attempts, waiting-cost sum).

    ``standard`` holds the trials' draws, shape (B, horizon, n); xi = factor @ draw.
    ``lost`` (B, horizon), when given, says which attempts the link drops: e is reset
    only by a delivered one, and a lost attempt pays its waiting cost too.
    Vectorised over trials, one step at a time, the states held as columns (n, B).
    """
    A = model.plant.A
    count, horizon, n = standard.shape
    draws = np.ascontiguousarray(standard.transpose(1, 2, 0))  # (horizon, n, B)
    sends = np.zeros(count, dtype=np.int64)
    regulation = np.zeros(count)
    e = np.zeros((n, count))
    for k in range(horizon):
        checkpoint()
        quadratic_form = _kernels.quadratic(e, weight)
        moved = _kernels.apply(A, e)
        delta = decide(law, k, e, quadratic_form, moved)
        sends += delta
        delivered = delta if lost is None else delta & ~lost[:, k]
        regulation += np.where(delivered, 0.0, quadratic_form)
        xi = _kernels.apply(factor, draws[k])
        moved += xi
        np.copyto(moved, xi, where=delivered)
        e = moved
    return sends, regulation


def _chunks(trials: int, chunk: int | None, horizon: int, n: int):
    if chunk is None:
        chunk = max(1, _MEMORY_FLOATS // (horizon * n))
    chunk = check_count("chunk", chunk)
    for start in range(0, trials, chunk):
        yield range(start, min(start + chunk, trials))


def _summary(theta: float, sends: np.ndarray, waited: np.ndarray, horizon: int):
    """(cost, cost_std, cost_se, rate, regulation) from per-trial send counts and waiting costs."""
    trials = sends.size
    rate = float(np.sum(sends)) / (trials * horizon)  # exact for a whole number of sends
    regulation = float(np.mean(waited / horizon))
    per_trial = theta * (sends / horizon) + waited / horizon
    std = float(np.std(per_trial, ddof=1)) if trials > 1 else math.nan
    return theta * rate + regulation, std, std / math.sqrt(trials), rate, regulation


def evaluate(
    problem: Problem,
    policy,
    *,
    trials: int,
    horizon: int,
    seed,
    chunk: int | None = None,
) -> Evaluation:
    """Time-domain Monte Carlo of one law: ``trials`` runs of ``horizon`` steps from e = 0.

    e[k+1] = (1 - delta[k] gamma[k]) A e[k] + xi[k], xi ~ N(0, Xi), with stage cost
    theta * delta + (1 - delta gamma) e'We, W = ``model.weight(delay)``; gamma = 0 with
    probability ``loss`` (a lost attempt), from coins of their own stream.

    Parameters
    ----------
    problem : Problem
    policy : str, tuple, Solution or callable
        See ``workers.monte_carlo.laws``. A callable gets e of shape (B, n) and returns
        bool (B,).
    trials : int
        Independent runs; trial i uses its own stream, so results are the same for any
        ``chunk``.
    horizon : int
        Steps per run.
    seed : int or numpy.random.SeedSequence
    chunk : int, optional
        Trials simulated at once (memory only: the result does not depend on it).
        Default: as many as need about 64 MB of noise.

    Returns
    -------
    Evaluation
    """
    problem = check_problem(problem)
    model, theta, delay = problem.model, problem.theta, problem.delay
    trials = check_count("trials", trials)
    horizon = check_count("horizon", horizon)
    root = seeds.root(seed)
    law = resolve(policy, theta, problem.loss)
    weight = problem.weight
    factor = _kernels.psd_sqrt(model.Xi)
    sends = np.empty(trials, dtype=np.int64)
    regulation = np.empty(trials)
    for block in _chunks(trials, chunk, horizon, model.n):
        standard = standard_noise(root, seeds.TIME_DOMAIN, block, horizon, model.n)
        lost = lost_coins(root, seeds.TIME_DOMAIN, block, horizon, problem.loss)
        sends[block.start:block.stop], regulation[block.start:block.stop] = run_mismatch(
            model, weight, law, factor, standard, lost
        )
    cost, std, se, rate, regulation_mean = _summary(theta, sends, regulation, horizon)
    return Evaluation(
        cost=cost, cost_std=std, cost_se=se, rate=rate, regulation=regulation_mean, theta=theta,
        policy=law.name, parameter=law.parameter, delay=delay, trials=trials, horizon=horizon,
        seed=seeds.record(root), loss=problem.loss,
    )
