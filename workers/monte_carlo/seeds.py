"""Random streams: every task's numbers derive from the sweep's seed (docs/model.md section 6).

Every stream is a child ``SeedSequence(entropy, spawn_key=seed's spawn_key + (purpose,
index...))``. The purposes below are the first entry under the caller's own key, so two
estimators never share numbers, and an index (a trial, a block of excursions, a theta)
gives each part of the work its own stream: results do not depend on how the work is
split into chunks or tasks.
"""
from __future__ import annotations

import numpy as np

from workers.errors import ArgumentError

__all__ = ["task_seed"]

# Stream purposes, the first spawn-key entry below the caller's own key.
TIME_DOMAIN = 1
RENEWAL = 2
PILOT = 3
CLOSED_LOOP = 4
BEST = 5
BEST_THRESHOLDS = 6
BEST_LAW = 7
DROPS = 8  # the lossy link's coins: (DROPS, the purpose they serve, index...)
BEST_LOSSLESS_LAW = 9  # voi_lossless's cycles, apart from voi's
CHANNEL = 10  # the channel's joint runs: (CHANNEL, loop, trial), and their coins under DROPS


def root(seed) -> np.random.SeedSequence:
    """The ``SeedSequence`` of ``seed`` (an int >= 0 or a SeedSequence)."""
    if isinstance(seed, np.random.SeedSequence):
        return seed
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ArgumentError(f"seed: must be a non-negative int or a numpy SeedSequence, got {seed!r}")
    return np.random.SeedSequence(int(seed))


def child(parent: np.random.SeedSequence, *key: int) -> np.random.SeedSequence:
    """``parent`` with ``key`` appended to its spawn key."""
    return np.random.SeedSequence(
        parent.entropy, spawn_key=tuple(parent.spawn_key) + tuple(int(k) for k in key),
        pool_size=parent.pool_size,
    )


def generator(parent: np.random.SeedSequence, *key: int) -> np.random.Generator:
    """A PCG64 generator on the stream ``child(parent, *key)``."""
    return np.random.Generator(np.random.PCG64(child(parent, *key)))


def task_seed(seed, *coordinates: int) -> np.random.SeedSequence:
    """The seed of one task: ``seed`` with the task's integer coordinates appended.

    Parameters
    ----------
    seed : int or numpy.random.SeedSequence
        The sweep's seed.
    *coordinates : int
        The task's place in the sweep, for example (system index, theta index).

    Returns
    -------
    numpy.random.SeedSequence
        Pass it as ``seed`` to any function of ``workers.monte_carlo``.
    """
    return child(root(seed), *coordinates)


def record(seed: np.random.SeedSequence) -> tuple:
    """(entropy, spawn_key): what a result stores of the seed it ran on."""
    return (seed.entropy, tuple(seed.spawn_key))
