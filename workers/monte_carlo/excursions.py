"""Excursions of e from xi without sending: the random part of the renewal estimates.

Each transmission restarts e at xi, so the cycle of the law "send when s(e) >= eta" is
an excursion of e from xi until the running maximum of its score passes eta. One batch
of excursions, simulated never sending, therefore gives the cycle of every eta, every
theta and every family; ``simulate_excursions`` returns its sums per threshold, which
``workers.monte_carlo.renewal`` turns into costs.

On a lossy link (docs/model.md section 8) a cycle ends at a delivered attempt; a lost one
leaves e to move on as if it had waited, so the excursion is the same path, and the
law attempts at every step its score is at or above eta. The loss coins are
integrated out: given the path, the m-th attempt ends the cycle with probability
(1 - loss) loss^(m-1), so each excursion contributes the conditional means of tau, R
and the attempts A (``LOSSY_ROWS``). Cycle costs are heavy-tailed at high loss, their
conditional means much less so.
"""
from __future__ import annotations

import math

import numpy as np

from workers.monte_carlo import _kernels
from workers.stopping import checkpoint

__all__ = ["LOSSY_ROWS", "simulate_excursions", "lossy_excursions"]


LOSSY_ROWS = 9
"""Rows of the lossy excursion sums: tau, tau^2, R, R^2, R tau, A, A^2, A R, A tau."""

_UNDELIVERED = 1e-12  # a lossy excursion stops once every threshold has delivered but this


def simulate_excursions(model, weight, families, grids, size, rng, factor, max_steps, stop_cost=math.inf,
                        loss=0.0, coins=False):
    """Simulate ``size`` excursions of e without sending, from e_1 = xi.

    With ``loss``, see ``lossy_excursions`` (the sums then have ``LOSSY_ROWS`` rows;
    ``coins`` is its).

    Excursion i stops once its running maximum of every family's score has passed that
    family's largest eta (or its waiting cost reached ``stop_cost``), or after
    ``max_steps`` steps. For eta = grids[f][k] the cycle of the law "send when
    score >= eta" has length tau = the first step j whose running maximum is >= eta and
    regulation R = the waiting cost of steps 1..tau-1. The excursions are vectorised;
    those that have stopped drop out.

    Returns
    -------
    sums : ndarray, shape (F, 5, K)
        Sums over the excursions of tau, tau^2, R, R^2 and R tau per threshold
        (K = the longest grid).
    censored : ndarray, shape (F, K)
        How many excursions did not reach the threshold (counted as if they sent at
        the step after they stopped, so their tau and R are lower bounds).
    steps : int
        Excursion steps simulated.
    """
    if loss:
        return lossy_excursions(model, weight, families, grids, size, rng, factor, max_steps, stop_cost, loss,
                                coins)
    A = model.plant.A
    n = model.n
    sizes = [len(g) for g in grids]
    # Per family: (lo, hi, tau, R, censored) -- thresholds lo..hi-1 get (tau, R).
    events = [[] for _ in families]
    e = _kernels.apply(factor, rng.standard_normal((n, size)))  # states as columns, (n, active)
    waited = np.zeros(size)
    running = [np.full(size, -np.inf) for _ in families]
    passed = [np.zeros(size, dtype=np.intp) for _ in families]
    steps = 0
    step = 1
    while True:
        checkpoint()
        steps += e.shape[1]
        done = np.ones(e.shape[1], dtype=bool)
        quadratic_form = _kernels.quadratic(e, weight)
        moved = _kernels.apply(A, e)
        for f, family in enumerate(families):
            score = _kernels.score(family, e, quadratic_form, moved)
            np.maximum(running[f], score, out=running[f])
            now = np.searchsorted(grids[f], running[f], side="right")
            advanced = now > passed[f]
            if advanced.any():
                events[f].append((passed[f][advanced], now[advanced], step, waited[advanced], False))
            passed[f] = now
            done &= now == sizes[f]
        waited = waited + quadratic_form
        if step == max_steps:
            done[:] = True
        else:
            done |= waited >= stop_cost
        if done.any():
            for f in range(len(families)):
                open_ = done & (passed[f] < sizes[f])
                if open_.any():
                    events[f].append(
                        (passed[f][open_], np.full(int(open_.sum()), sizes[f]), step + 1, waited[open_], True)
                    )
            keep = ~done
            if not keep.any():
                break
            moved, waited = moved[:, keep], waited[keep]
            running = [r[keep] for r in running]
            passed = [p[keep] for p in passed]
        e = moved + _kernels.apply(factor, rng.standard_normal((n, moved.shape[1])))
        step += 1

    K = max(sizes)
    sums = np.zeros((len(families), 5, K))
    censored = np.zeros((len(families), K))
    for f, size_f in enumerate(sizes):
        if not events[f]:
            continue
        lo = np.concatenate([event[0] for event in events[f]])
        hi = np.concatenate([event[1] for event in events[f]])
        tau = np.concatenate([np.full(len(event[0]), float(event[2])) for event in events[f]])
        R = np.concatenate([event[3] for event in events[f]])
        flag = np.concatenate([np.full(len(event[0]), float(event[4])) for event in events[f]])
        for row, value in enumerate((tau, tau * tau, R, R * R, R * tau, flag)):
            # A difference array: +value at lo, -value at hi, summed up.
            difference = np.bincount(lo, value, size_f + 1) - np.bincount(hi, value, size_f + 1)
            total = np.cumsum(difference)[:size_f]
            if row < 5:
                sums[f, row, :size_f] = total
            else:
                censored[f, :size_f] = total
    return sums, censored, steps


def lossy_excursions(model, weight, families, grids, size, rng, factor, max_steps, stop_cost, loss, coins=False):
    """``simulate_excursions`` on a link that drops each attempt with probability ``loss``.

    Every threshold k of a family holds, per excursion, the probability ``undelivered``
    that no attempt has yet arrived; at a step whose score is >= eta_k, an attempt is
    made with that probability and arrives with (1 - loss) times it, which ends the
    cycle there (tau = the step, R = the waiting cost before it). An excursion stops
    once every threshold's undelivered probability is below 1e-12, or (censored: the
    rest counted as arriving at the next step) after ``max_steps`` steps or a waiting
    cost of ``stop_cost``.

    With ``coins``, each attempt's coin is integrated out where it lands and the rest
    drawn (one coin per excursion and step, shared by the thresholds): an attempt adds
    (1 - loss) times its step and waiting cost, and the threshold goes on (undelivered
    1) only if the coin says lost. The sums have the same means, and an excursion
    simulates the steps of its longest threshold's cycle, not those until every
    delivery is certain.

    Returns
    -------
    sums : ndarray, shape (F, LOSSY_ROWS, K)
        Sums over the excursions of the conditional means' tau, tau^2, R, R^2, R tau,
        A, A^2, A R and A tau.
    censored : ndarray, shape (F, K)
        Sums of the probability still undelivered when an excursion was cut.
    steps : int
    """
    A = model.plant.A
    n = model.n
    K = max(len(g) for g in grids)
    sums = np.zeros((len(families), LOSSY_ROWS, K))
    censored = np.zeros((len(families), K))
    ranks = [np.arange(len(g))[:, None] for g in grids]
    # Per family, shape (K_f, active): undelivered probability, and the conditional means.
    undelivered = [np.ones((len(g), size)) for g in grids]
    means = [np.zeros((3, len(g), size)) for g in grids]  # tau, R, attempts
    e = _kernels.apply(factor, rng.standard_normal((n, size)))
    waited = np.zeros(size)
    steps = 0
    step = 1
    while True:
        checkpoint()
        steps += e.shape[1]
        quadratic_form = _kernels.quadratic(e, weight)
        moved = _kernels.apply(A, e)
        done = np.ones(e.shape[1], dtype=bool)
        if coins:
            delivered = rng.random(e.shape[1]) >= loss
        for f, family in enumerate(families):
            score = _kernels.score(family, e, quadratic_form, moved)
            attempting = ranks[f] < np.searchsorted(grids[f], score, side="right")[None, :]
            tried = np.where(attempting, undelivered[f], 0.0)
            arrived = (1 - loss) * tried
            means[f][0] += arrived * step
            means[f][1] += arrived * waited
            means[f][2] += tried
            if coins:
                undelivered[f] = np.where(attempting & delivered[None, :], 0.0, undelivered[f])
            else:
                undelivered[f] -= arrived
            done &= undelivered[f].max(axis=0) < _UNDELIVERED
        waited = waited + quadratic_form
        cut = np.zeros_like(done) if step < max_steps else ~done
        cut |= ~done & (waited >= stop_cost)
        done |= cut
        if done.any():
            for f in range(len(families)):
                rest = undelivered[f][:, done] * cut[done][None, :]
                tau, R, attempts = means[f][:, :, done]
                tau = tau + rest * (step + 1)
                R = R + rest * waited[done]
                K_f = len(grids[f])
                for row, value in enumerate((tau, tau * tau, R, R * R, R * tau, attempts, attempts * attempts,
                                             attempts * R, attempts * tau)):
                    sums[f, row, :K_f] += value.sum(axis=1)
                censored[f, :K_f] += rest.sum(axis=1)
            keep = ~done
            if not keep.any():
                break
            moved, waited = moved[:, keep], waited[keep]
            undelivered = [u[:, keep] for u in undelivered]
            means = [m[:, :, keep] for m in means]
        e = moved + _kernels.apply(factor, rng.standard_normal((n, moved.shape[1])))
        step += 1
    return sums, censored, steps
