"""The registry of figure kinds: which kinds there are, which a dataset can draw, and the
one entry that draws a kind (``figure``), names it for keeping (``figure_name``) and
writes it as a PNG."""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from service.figures.channel import _channel
from service.figures.common import DPI, SelectionError, _checked_theta, _Sweep, _system_index
from service.figures.costs import _costs, _frontier, _tradeoff
from service.figures.excess import _excess
from service.figures.joint import _joint, _stored_theta
from service.figures.parametric import _independent, _parametric
from service.figures.thresholds import _thresholds
from service.figures.value import _off_cell, _value, _value_cell
from storage.dataset import parameter_names
from storage.names import CHANNEL_DONE, CHANNEL_JOINT_LAW
from storage.paths import replace_file

SWEEP_KINDS = ("value", "thresholds", "costs", "tradeoff", "excess", "frontier")
"""The figures of every sweep: the paper's four, the excess and the frontier."""

PARAMETER_KINDS = ("parameter", "heatmap")
"""The figures of a sweep with plant parameters (templates)."""

CHANNEL_KINDS = ("channel", "joint")
"""The figures of a sweep whose loops share a channel: ``joint`` only with ``"joint": true``."""

KINDS = SWEEP_KINDS + PARAMETER_KINDS + CHANNEL_KINDS


def figure(dataset: xr.Dataset, kind: str, *, system=None, theta=None, parameter=None,
           policy=None, at=None) -> Figure:
    """One of the paper's figures of a sweep, on its own Agg canvas.

    Parameters
    ----------
    dataset : xarray.Dataset
        A sweep's dataset (``storage.dataset``), finished or still running.
    kind : {"value", "thresholds", "costs", "tradeoff", "excess", "frontier", "parameter", "heatmap", "channel",
            "joint"}
    system : str or int, optional
        A system label, or a position along ``system``. For ``value``, the cell's
        system (default: the first). For the other kinds, draw only this system
        (default: every system, at most ``MAX_PANELS`` panels for costs, tradeoff and
        excess). Not used by ``parameter``, ``heatmap``, ``channel`` and ``joint``.
    theta : float, optional
        For ``value``: the finished cell whose theta is nearest to this (default: the
        middle of the sweep's theta values). For ``parameter`` and ``heatmap``: the
        theta nearest to this (default: the middle one). ``joint`` draws the law the
        dataset stores, at theta = 0 (the channel's free slot), and refuses another
        theta. The other kinds draw every theta.
    parameter : str or sequence of str, optional
        ``parameter``: the plant parameter on the x axis (default: the first).
        ``heatmap``: the two on the x and y axes (default: the first two).
    policy : str, optional
        ``heatmap``: the law whose excess is drawn (default: the best one but voi,
        by median excess).
    at : mapping of str to float, optional
        ``parameter`` and ``heatmap``: values of the parameters not drawn (each the
        nearest value the sweep has); by default the first value of each.

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    SelectionError
        A ``ValueError`` naming the argument when one is unknown or malformed, or when
        ``parameter`` or ``heatmap`` is asked of a sweep without parameters, or
        ``channel`` of a sweep without a channel, or ``joint`` of one without ``joint``.
    """
    _checked_kind(kind)
    system_index = _system_index(dataset, system)
    theta = _checked_theta(theta)
    if kind in CHANNEL_KINDS:
        result = _joint(_Sweep(dataset), theta) if kind == "joint" else _channel(_Sweep(dataset))
    elif kind in PARAMETER_KINDS:
        result = _parametric(_Sweep(dataset), kind, theta, parameter, policy, at)
    else:
        draw = {"value": _value, "thresholds": _thresholds, "costs": _costs,
                "tradeoff": _tradeoff, "excess": _excess, "frontier": _frontier}[kind]
        result = draw(_Sweep(dataset), system_index, theta)
    FigureCanvasAgg(result)
    return result


def figure_name(dataset: xr.Dataset, kind: str, *, system=None, theta=None, parameter=None,
                policy=None, at=None) -> str | None:
    """A name for the figure ``figure`` draws with these arguments, for keeping it.

    Of a dataset that no longer changes, arguments that give one name draw one figure:
    ``value`` is named by the cell it draws (and the theta asked for, when that is not
    the cell's own), the other kinds by the system selected. None when ``parameter``,
    ``policy`` or ``at`` is given: those figures are not kept.

    Raises
    ------
    SelectionError
        As ``figure`` does, for an unknown kind, system or theta.
    """
    _checked_kind(kind)
    system_index = _system_index(dataset, system)
    theta = _checked_theta(theta)
    if parameter is not None or policy is not None or at is not None:
        return None
    if kind in PARAMETER_KINDS:
        return None if theta is not None else kind
    if kind in CHANNEL_KINDS:
        if kind == "joint":
            _stored_theta(theta)  # a kept figure is theta = 0's: another theta is refused, not served it
        return kind
    if kind != "value":
        return kind if system_index is None else f"{kind}-system{system_index}"
    sweep = _Sweep(dataset)
    s, t = _value_cell(sweep, system_index, theta)
    if t is None:
        return f"value-system{s}-nothing"
    return f"value-system{s}-theta{t}" + (f"-near{theta:.4g}" if _off_cell(sweep, t, theta) else "")


def kinds_of(dataset: xr.Dataset) -> tuple[str, ...]:
    """The kinds ``dataset`` can draw: every sweep's, then those its parameters and its
    channel allow (``joint`` where the dataset has the joint law)."""
    values = {name: np.asarray(dataset[name].values, dtype=float) for name in parameter_names(dataset)}
    channel = () if CHANNEL_DONE not in dataset else CHANNEL_KINDS if any(
        name in dataset for name in CHANNEL_JOINT_LAW) else CHANNEL_KINDS[:1]
    return SWEEP_KINDS + PARAMETER_KINDS[:min(len(_independent(values)), 2)] + channel


def render_png(dataset: xr.Dataset, kind: str, **selection) -> bytes:
    """The figure of ``figure(dataset, kind, **selection)`` as PNG bytes (for the REST route)."""
    result = figure(dataset, kind, **selection)
    buffer = io.BytesIO()
    result.savefig(buffer, format="png", dpi=DPI)
    return buffer.getvalue()


def save_plot(dataset: xr.Dataset, kind: str, path, **selection) -> Path:
    """Write ``render_png(dataset, kind, **selection)`` to ``path``; return the path.

    The file is replaced atomically, so a reader never sees half a PNG.
    """
    path = Path(path)
    replace_file(path, render_png(dataset, kind, **selection))
    return path


def _checked_kind(kind) -> None:
    if not isinstance(kind, str) or kind not in KINDS:
        raise SelectionError("kind", f"must be one of {', '.join(KINDS)}; got {kind!r}")
