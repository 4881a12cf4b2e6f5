"""A sweep's settings, derived once from its file: what every task, ``voi-sweep solve`` and
the dataset's ``resolved`` attribute read.

``Settings`` is built by the sweep file (``service.sweepfile.SweepSpec.settings``) and is
frozen: the coordinator ships it to every Dask task, the command line's ``solve`` reads it,
and ``Settings.resolved`` is its serialisation, stored with the dataset. Nothing here
knows the sweep file's form (no pydantic): the numerics' side of the arrow.

``problem`` gives the ``Problem`` of a (system, theta) cell, with the system's loss;
``solver_options`` the arguments of ``workers.value_iteration.solve``. A sweep whose
loops share one channel (docs/model.md section 9) carries its ``Channel``.

The stored grid
---------------
``stored_points_per_dim`` gives the points per axis on which each cell's h, Eh and voi
are stored for the figures; it depends on the system's n. Systems of different n share
the dataset's g_i axes, each as long as the longest of the systems that have it
(``Settings.grid_points``); a system with fewer points is padded.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from workers.model import Model
from workers.monte_carlo.laws import SEARCHED
from workers.problem import Problem

__all__ = ["Settings", "Channel", "stored_points_per_dim", "SOLVED_IN_CELLS"]

# The stored grid functions are for plots: 101 points per axis up to n = 2, and above
# that the largest odd count (odd so that a symmetric box has e = 0 on the grid) whose
# n-dimensional grid stays within the points of the 2-D grid.
_STORED_POINTS = 101
_STORED_GRID_BUDGET = _STORED_POINTS**2

SOLVED_IN_CELLS = ("voi", "voi_lossless")
"""The laws that need each cell's value-iteration Solution: their costs are found in the cells."""


@dataclass(frozen=True)
class Channel:
    """The channel the sweep's loops share, resolved (docs/model.md section 9).

    Attributes
    ----------
    budgets : tuple of float, length B
        Average transmissions a step, all loops together; strictly increasing, > 0.
    slots : tuple of int, length S
        Slot counts m (at most m loops send each step); strictly increasing, >= 1.
    policies : tuple of str, length P
        The schedulers simulated, a subset of ``workers.channel.SCHEDULERS``.
    trials, horizon, seed : int
        The joint simulation of the schedulers: ``trials`` runs of ``horizon`` steps per
        slot count, common random numbers from ``seed``.
    joint : bool
        Also the exact optimum of one slot for the two loops (docs/model.md section 12) and
        its law simulated on the same numbers (``workers.joint``).
    """

    budgets: tuple
    slots: tuple
    policies: tuple
    trials: int
    horizon: int
    seed: int
    joint: bool = False

    def resolved(self) -> dict:
        """As JSON: the ``channel`` entry of ``Settings.resolved`` (``joint`` only when asked,
        so that the settings of stores laid out before it read the same)."""
        return {"budgets": list(self.budgets), "slots": list(self.slots), "policies": list(self.policies),
                "trials": self.trials, "horizon": self.horizon, "seed": self.seed,
                **({"joint": True} if self.joint else {})}


def stored_points_per_dim(n: int, points_per_dim: int | None, requested: int | None = None) -> int:
    """The length of each g_i axis of the dataset: the grid h, Eh and voi are stored on.

    Parameters
    ----------
    n : int
        State dimension.
    points_per_dim : int or None
        The sweep's ``value_iteration.points_per_dim``.
    requested : int or None
        The sweep's ``value_iteration.stored_points_per_dim``.

    Returns
    -------
    int
        ``requested`` when it is set. Otherwise a grid fit for plots: 101 for n <= 2,
        else the largest odd count whose n-dimensional grid has at most 101**2 points
        (21 for n = 3), or ``points_per_dim`` when that is larger (the solver's grid is
        then stored as it is). Each cell's functions are evaluated on that many points
        per axis spanning its own box (``Solution.on_grid``: E h by the solver's own
        quadrature over its nodes, h and VoI from it), so a solver grid coarser than
        the stored one is not interpolated linearly but through the Bellman equation.
    """
    if requested is not None:
        return requested
    count = min(_STORED_POINTS, int(math.floor(_STORED_GRID_BUDGET ** (1 / n) + 1e-9)))
    count -= 1 - count % 2
    return max(count, 5, points_per_dim or 0)


@dataclass(frozen=True)
class Settings:
    """Everything one sweep runs with, resolved from its file (defaults filled in).

    Attributes
    ----------
    name : str
        The sweep's name ("sweep" when the file has none).
    labels : tuple of str, length S
        The systems, templates expanded, in file order.
    parameter_names : tuple of str
        The templates' parameters, each a coordinate along ``system``.
    losses : tuple of float, length S
        Each system's drop probability, in [0, 1).
    thetas : tuple of float, length T
        Strictly increasing: the prices, or in a sweep by rate the target rates.
    sizes : tuple of (int, int, int), length S
        Each system's state, input and output dimensions (n, m, p).
    delay : {"one-step", "none"}
    points_per_dim, half_width, tol, max_iter
        Value iteration's settings (None: the solver chooses per cell).
    requested_stored_points : int or None
        The file's ``value_iteration.stored_points_per_dim``.
    policies : tuple of str
    trials, horizon, parameters, seed : int
        The Monte Carlo's settings (``parameters``: points per search curve).
    estimator : {"renewal", "runs_from_zero"}
    closed_loop_trials, closed_loop_horizon : int or None
        None when the sweep has no closed loop.
    retries : int
        Retries of a cell that raises (a run's option, not the file's).
    channel : Channel or None
        The channel the loops share; None when the sweep has none.
    by_rate : bool
        A sweep by rate (docs/model.md section 11): ``thetas`` are target attempt rates, and
        each cell finds its price (``workers.by_rate``).
    """

    name: str
    labels: tuple
    parameter_names: tuple
    losses: tuple
    thetas: tuple
    sizes: tuple
    delay: str
    points_per_dim: int | None
    half_width: float | None
    tol: float
    max_iter: int
    requested_stored_points: int | None
    policies: tuple
    trials: int
    horizon: int
    parameters: int
    seed: int
    estimator: str
    closed_loop_trials: int | None
    closed_loop_horizon: int | None
    retries: int = 1
    channel: Channel | None = None
    by_rate: bool = False

    def stored_points(self, system: int) -> int:
        """The points per axis on which system ``system``'s grid functions are stored."""
        return stored_points_per_dim(self.sizes[system][0], self.points_per_dim,
                                     self.requested_stored_points)

    @property
    def grid_points(self) -> tuple:
        """The lengths of the dataset's g_i axes: axis i as long as the longest of the
        systems with more than i states."""
        n = max(size[0] for size in self.sizes)
        return tuple(max(self.stored_points(s) for s, size in enumerate(self.sizes) if size[0] > axis)
                     for axis in range(n))

    def problem(self, model: Model, system: int, theta_index: int = 0) -> Problem:
        """The ``Problem`` of cell (system, theta_index): the system's model and loss (in a
        sweep by rate at theta 1, a placeholder: the cell finds its price)."""
        theta = 1.0 if self.by_rate else self.thetas[theta_index]
        return Problem(model, theta, self.delay, self.losses[system])

    @property
    def solver_options(self) -> dict:
        """The keyword arguments of ``workers.value_iteration.solve``."""
        return dict(points_per_dim=self.points_per_dim, half_width=self.half_width, tol=self.tol,
                    max_iter=self.max_iter)

    @property
    def searched(self) -> tuple:
        """The policies whose parameter comes from a search curve."""
        return tuple(policy for policy in SEARCHED if policy in self.policies)

    @property
    def system_policies(self) -> tuple:
        """The laws whose best costs the system task finds for every theta at once.

        The renewal estimator serves every theta of a threshold law with one batch of
        cycles, and periodic is exact; only voi and voi_lossless, which need each cell's
        solution, are left to the cells. The paper's runs from e = 0 run per theta, in the
        cells.
        """
        if self.estimator != "renewal":
            return ()
        return tuple(policy for policy in self.policies if policy not in SOLVED_IN_CELLS)

    def steps_per_cell(self) -> int:
        """Simulated steps of one cell: a measure of its work."""
        steps = len(self.policies) * self.trials * self.horizon
        if self.closed_loop_trials:
            steps += len(self.policies) * self.closed_loop_trials * self.closed_loop_horizon
        return steps

    def resolved(self) -> dict:
        """These settings as JSON (the dataset's ``resolved`` attribute); ``retries`` left out.

        ``value_iteration.points_per_dim`` stays null when the solver chooses per cell
        (each cell's choice is in the dataset); ``stored_points_per_dim`` gives each
        system's points per axis of the stored grid. ``parameters`` names the templates'
        parameters; ``loss``, ``n``, ``m`` and ``p`` give each system's; ``channel`` the
        shared channel (null when there is none).
        """
        closed_loop = None if self.closed_loop_trials is None else {
            "trials": self.closed_loop_trials, "horizon": self.closed_loop_horizon}
        return {
            "name": self.name,
            "labels": list(self.labels),
            "parameters": list(self.parameter_names),
            "loss": list(self.losses),
            "rate" if self.by_rate else "theta": list(self.thetas),
            "n": [n for n, _, _ in self.sizes],
            "m": [m for _, m, _ in self.sizes],
            "p": [p for _, _, p in self.sizes],
            "delay": self.delay,
            "value_iteration": {
                "points_per_dim": self.points_per_dim, "half_width": self.half_width, "tol": self.tol,
                "max_iter": self.max_iter, "stored_points_per_dim": self.requested_stored_points,
            },
            "monte_carlo": {
                "policies": list(self.policies), "trials": self.trials, "horizon": self.horizon,
                "parameters": self.parameters, "seed": self.seed, "estimator": self.estimator,
            },
            "closed_loop": closed_loop,
            "channel": None if self.channel is None else self.channel.resolved(),
            "stored_points_per_dim": [self.stored_points(s) for s in range(len(self.sizes))],
        }
