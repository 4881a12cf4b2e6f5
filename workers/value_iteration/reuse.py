"""What the solves of one system share (``Reuse``): its coordinates, the operators of
small grids, and the last solve, which warm-starts the next one."""

from __future__ import annotations

import math

from workers.model import Model
from workers.value_iteration.bellman import _Operator
from workers.value_iteration.coordinates import _Coordinates

_KEPT_NODES = 10_000  # operators of grids up to this many nodes are kept for the next solve


class Reuse:
    """Pass one to ``solve(..., reuse=...)`` for a run of solves of one system (a block's
    thetas, in order): they share the system's coordinates and, on a grid they have in
    common (a fixed ``points_per_dim`` and ``half_width``), its operator (the
    interpolation matrices and the kink's set-up, all independent of theta); and each
    solve starts its first iteration from the last one's law at the new theta (h and
    the stationary law: ``_warm_start``) when its grid is the last one's (elsewhere the
    pilot's start, at the solve's own theta, took as many iterations and no
    interpolation). A solve of another model starts afresh: no warm start, coordinates
    or operator ever carries over between systems.

    A warm start changes what the iterations stop at within ``tol`` (J* is bracketed by
    J_low and J_high, less than ``tol`` apart, either way); the grid, the box and the
    rounds are chosen as without it. Without one (a grid of its own) the solve is the
    single solve's.
    """

    def __init__(self):
        self._model = None
        self._coordinates: dict = {}
        self._operators: dict = {}
        self._last: dict = {}

    def coordinates(self, model: Model, delay: str, loss: float) -> _Coordinates:
        """The coordinates of (model, delay, loss), built once."""
        if model is not self._model:  # another system
            self._model, self._coordinates, self._operators = model, {}, {}
            self._last = {}  # a warm start never crosses systems
        key = (delay, float(loss))
        if key not in self._coordinates:
            self._coordinates[key] = _Coordinates(model, delay, loss)
        return self._coordinates[key]

    def operator(self, coordinates: _Coordinates, half_width, points_per_dim, max_memory: int) -> _Operator:
        """``_Operator(coordinates, half_width, points_per_dim, max_memory)``, the same one
        again for the same grid (of at most ``_KEPT_NODES`` nodes)."""
        key = (id(coordinates), tuple(float(w) for w in half_width), tuple(int(k) for k in points_per_dim),
               max_memory)
        op = self._operators.get(key)
        if op is None or op.coordinates is not coordinates:
            op = _Operator(coordinates, half_width, points_per_dim, max_memory)
            if math.prod(op.shape) <= _KEPT_NODES:
                self._operators = {k: v for k, v in self._operators.items() if k[0] == id(coordinates)}
                self._operators[key] = op
        return op

    def warm(self, coordinates: _Coordinates):
        """The last solve's final truncation for these coordinates (None if none), handed
        over once: the reuse keeps no grid of it while the next solve builds its own."""
        for key, kept in self._coordinates.items():
            if kept is coordinates:
                return self._last.pop(key, None)
        return None

    def keep(self, coordinates: _Coordinates, truncation) -> None:
        """Keep ``truncation`` (a solve's last) to warm-start the next solve of ``coordinates``."""
        for key, kept in self._coordinates.items():
            if kept is coordinates:
                self._last[key] = truncation
