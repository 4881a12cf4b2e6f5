"""What a sweep asks for, and the limits it must stay within.

``estimate`` gives a sweep's work and memory; ``check_limits`` refuses a valid sweep over
the configured ``service.config.Limits``, naming the variable that sets each limit.
``check_expansion`` counts the systems templates expand to before any is expanded, and
``value_iteration_faults`` refuses the systems whose value iteration is sure to fail (a
grid over its memory, too many dimensions, no noise), both while the file is validated.
"""
from __future__ import annotations

import math
from typing import Any

from service.sweepfile.faults import Fault, LimitError, _Faults, _LimitFaults
from workers.model import derive

__all__ = ["EXPANSION_CEILING", "estimate", "check_limits", "check_expansion", "value_iteration_faults"]

EXPANSION_CEILING = 100_000
"""Systems the templates of one sweep may expand to when no ``Limits`` are given (with
limits, ``max_systems`` applies). Counted before anything is expanded."""


def check_expansion(counts: list[tuple[int, int]], maximum: int | None) -> None:
    """Refuse, before expanding anything, templates that give too many systems.

    Parameters
    ----------
    counts : list of (int, int)
        (place in the file's ``systems``, systems that entry expands to).
    maximum : int or None
        ``Limits.max_systems``; None: ``EXPANSION_CEILING``.
    """
    total = sum(count for _, count in counts)
    ceiling = EXPANSION_CEILING if maximum is None else maximum
    if total <= ceiling:
        return
    largest = sorted((count, index) for index, count in counts if count > 1)[::-1][:3]
    detail = ", ".join(f"systems[{index}] gives {count}" for count, index in largest)
    if maximum is None:
        counted = f"the templates expand to {total} systems ({detail})" if largest else f"{total} systems"
        raise _Faults([Fault("systems", f"{counted}, over the {EXPANSION_CEILING} any sweep may hold")])
    # systems listed one by one, no template among them, are counted as check_limits counts them
    counted = f"{total} systems after expanding the templates ({detail})" if largest else f"{total} systems"
    fault = Fault("systems", f"{counted} exceed the limit of {maximum} (VOI_SWEEP_MAX_SYSTEMS)")
    raise _LimitFaults([fault], {"systems": total})


def value_iteration_faults(spec, systems) -> list[Fault]:
    """Each system whose value iteration is sure to fail, refused before anything runs.

    Refused: Xi = 0 (nothing to schedule), a visited subspace of more than
    ``MAX_REACHABLE_DIM`` dimensions (``dimension_refusal``), and a grid whose memory exceeds
    ``MAX_MEMORY_BYTES`` (``least_grid``: with ``half_width`` the grid itself, else the
    first box at the coarsest spacing, which grows with theta, so the largest theta
    speaks for all), and a theta over the plant's ``largest_theta``. A fault that recurs
    in a template is reported once, with the count of the others.
    """
    from workers.problem import Problem
    from workers.value_iteration import MAX_MEMORY_BYTES, SingularNoiseError, dimension_refusal, least_grid
    from workers.value_iteration.solution import theta_refusal

    settings, theta = spec.value_iteration, float(spec.thetas[-1])
    # the setting that sizes the grid, when one does: its node count, else its box
    where = ("value_iteration.points_per_dim" if settings.points_per_dim is not None
             else "value_iteration.half_width" if settings.half_width is not None else None)
    first: dict[tuple[int, str], list] = {}
    for system in systems:
        model = derive(system.plant)
        try:
            grid = least_grid(model, theta, delay=spec.delay,
                              points_per_dim=settings.points_per_dim, half_width=settings.half_width)
        except SingularNoiseError as error:
            kind, fault = "noise", Fault(f"systems[{system.entry}]", f"system {system.label!r}: {error}")
        else:
            refusal = dimension_refusal(grid.reachable_dim, system.dims[0])
            too_high = spec.axis == "theta" and theta_refusal(Problem(model, theta, spec.delay))
            if too_high:
                kind, fault = "theta", Fault("theta", f"system {system.label!r}: theta {too_high}")
            elif refusal:
                kind, fault = "dimension", Fault(f"systems[{system.entry}]", f"system {system.label!r}: {refusal}")
            elif grid.bytes > MAX_MEMORY_BYTES:
                # the sentence ``solve`` refuses with: the same figure and advice
                kind, fault = "memory", Fault(where or f"systems[{system.entry}]", (
                    f"system {system.label!r} at theta {theta:.6g}: {grid.refusal(MAX_MEMORY_BYTES)}"))
            else:
                continue
        key = (system.entry, kind)
        if key in first:
            first[key][1] += 1
        else:
            first[key] = [fault, 0]
    faults = []
    for fault, more in first.values():
        if more:
            fault = Fault(fault.location, f"{fault.reason} (and {more} more systems of this entry)")
        faults.append(fault)
    if where is not None:  # one grid setting for every system: say it once
        faults = [fault for index, fault in enumerate(faults)
                  if fault.location != where or all(f.location != where for f in faults[:index])]
    return faults


def _largest_n(spec) -> int:
    return max(n for n, _, _ in spec.sizes)


def _largest_solved_dim(spec) -> int:
    """The largest dimension d a system's grid has: its reachable subspace's, which
    ``points_per_dim`` counts per axis (``solve`` works on it), n for none."""
    from workers.value_iteration import SingularNoiseError, least_grid

    points = spec.value_iteration.points_per_dim
    dims = []
    for system, (n, _, _) in zip(spec.systems, spec.sizes):
        try:
            dims.append(least_grid(derive(system.plant), float(spec.thetas[-1]), delay=spec.delay,
                                   points_per_dim=points).reachable_dim)
        except SingularNoiseError:  # refused when the sweep is read; counted at n here
            dims.append(n)
    return max(dims)


def estimate(spec) -> dict[str, Any]:
    """The work and memory a sweep asks for.

    Returns
    -------
    dict
        ``systems`` (templates expanded), ``thetas``, ``cells``, ``policies``; ``steps``: simulated steps,
        systems * thetas * policies * trials * horizon for the Monte Carlo plus the same
        product for the closed loop, plus slots * schedulers * trials * horizon * systems
        for the channel (``channel_steps`` alone); ``grid_points_per_cell``: points_per_dim ** d
        of the largest d, the dimension of the subspace a system is solved on (n, or its
        reachable subspace's), or None when the solver chooses; ``stored_points_per_cell``: the
        points each cell's h, Eh and voi are stored on (the dataset's grid, padded for a
        smaller system); ``stored_bytes``: size of the dataset's grid functions (h, Eh, voi in
        float64).
    """
    systems, thetas = len(spec.systems), len(spec.thetas)
    policies = len(spec.monte_carlo.policies)
    cells = systems * thetas
    steps = cells * policies * spec.monte_carlo.trials * spec.monte_carlo.horizon
    if spec.closed_loop is not None:
        steps += cells * policies * spec.closed_loop.trials * spec.closed_loop.horizon
    channel_steps = 0
    if spec.channel is not None:
        # every scheduler at every slot count simulates all the loops together
        channel = spec.channel.resolved(spec.monte_carlo.seed)
        channel_steps = len(channel.slots) * len(channel.policies) * channel.trials * channel.horizon * systems
        if channel.joint:  # and the joint law, once, on the same runs
            channel_steps += channel.trials * channel.horizon * systems
    steps += channel_steps
    points = spec.value_iteration.points_per_dim
    stored = math.prod(spec.settings().grid_points)
    return {
        "systems": systems,
        "thetas": thetas,
        "cells": cells,
        "policies": policies,
        "steps": steps,
        "channel_steps": channel_steps,
        "grid_points_per_cell": None if points is None else points**_largest_solved_dim(spec),
        "stored_points_per_cell": stored,
        "stored_bytes": cells * 3 * stored * 8,
    }


def check_limits(spec, limits) -> dict[str, Any]:
    """Refuse a sweep over a limit; return the estimate otherwise.

    Parameters
    ----------
    spec : SweepSpec
    limits : service.config.Limits or any object with its ``max_*`` attributes

    Raises
    ------
    LimitError
        With one fault per exceeded limit, quoting the estimate and the variable
        that sets the limit.
    """
    figures = estimate(spec)
    faults = []
    if figures["systems"] > limits.max_systems:
        faults.append(Fault("systems", f"{figures['systems']} systems exceed the limit of "
                                       f"{limits.max_systems} (VOI_SWEEP_MAX_SYSTEMS)"))
    if figures["thetas"] > limits.max_thetas:
        faults.append(Fault("theta", f"{figures['thetas']} theta values exceed the limit of "
                                     f"{limits.max_thetas} (VOI_SWEEP_MAX_THETAS)"))
    grid = figures["grid_points_per_cell"]
    if grid is not None and grid > limits.max_grid_points:
        faults.append(Fault(
            "value_iteration.points_per_dim",
            f"{spec.value_iteration.points_per_dim}**{_largest_solved_dim(spec)} = {grid} grid points per "
            f"cell exceed the limit of {limits.max_grid_points} (VOI_SWEEP_MAX_GRID_POINTS)",
        ))
    stored = figures["stored_points_per_cell"]
    if spec.value_iteration.stored_points_per_dim is not None and stored > limits.max_grid_points:
        faults.append(Fault(
            "value_iteration.stored_points_per_dim",
            f"{spec.value_iteration.stored_points_per_dim}**{_largest_n(spec)} = {stored} stored grid points "
            f"per cell exceed the limit of {limits.max_grid_points} (VOI_SWEEP_MAX_GRID_POINTS)",
        ))
    if figures["steps"] > limits.max_steps:
        # named by the section that asks for most of them
        faults.append(Fault(
            "channel" if 2 * figures["channel_steps"] > figures["steps"] else "monte_carlo",
            f"an estimated {figures['steps']:.3g} simulated steps (systems x thetas x policies "
            f"x trials x horizon, plus the closed loop and the channel) exceed the limit of "
            f"{limits.max_steps:.3g} (VOI_SWEEP_MAX_STEPS)",
        ))
    if faults:
        raise LimitError(faults, figures)
    return figures
