"""A Dask preload for the embedded cluster's workers: it lowers the priority of the
worker process it runs in, so that the API process, which shares the machine with them,
gets a core first when both are runnable.

The workers simulate for minutes on end; a request takes a millisecond. Without this the
kernel shares the cores evenly, and a request waits for a worker's time slice to end.
Niceness is inherited, so a worker the nanny restarts is lowered once again, from the
API's own priority. ``service.cluster.connect`` names this module in ``preload``.
"""
from __future__ import annotations

import os

NICENESS = 10
"""Added to the worker's niceness (0 to 19, higher yields sooner): 10 gives the API
process about ten times the CPU share of one worker when both want a core."""


def dask_setup(worker) -> None:
    os.nice(NICENESS)
