"""The figures against plant parameters of a sweep with templates: J* and each law's
excess against one parameter (parameter), and over two (heatmap)."""
from __future__ import annotations

import math

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import PercentFormatter

from service.figures.common import (SelectionError, _NOTHING_DONE, _SYSTEM_LINES, _SYSTEM_MARKERS, _Sweep, _new_figure,
                                    _notice, _panels, _suptitle)
from service.figures.excess import _excess_lines, _excess_percent, _excess_view, _mark_off_scale
from storage.dataset import parameter_names
from storage.names import LOSS

MAX_GROUPS = 6
"""Lines of J* against a parameter, one per value of the other parameters."""

ANNOTATED_CELLS = 100
"""A heatmap with at most this many cells prints each cell's value."""


class _Parametric:
    """The plant parameters of a sweep and the systems a parametric figure draws."""

    def __init__(self, sweep: _Sweep, kind: str, theta: float | None, parameter, at):
        self.names = parameter_names(sweep.dataset)
        if not self.names:
            raise SelectionError("kind", f"{kind!r} draws results against plant parameters, and this "
                                         "sweep has none (a system template in the sweep file gives them)")
        needed = 2 if kind == "heatmap" else 1
        self.values = {name: np.asarray(sweep.dataset[name].values, dtype=float) for name in self.names}
        independent = _independent(self.values)
        if len(independent) < needed:
            raise SelectionError("kind", f"'heatmap' needs two plant parameters, one not a function of "
                                         f"the other; this sweep has only {independent[0]!r} (draw it "
                                         f"with kind 'parameter')")
        self.drawn = self._checked_drawn(parameter, needed, independent)
        self.t = (len(sweep.thetas) // 2 if theta is None
                  else int(np.abs(sweep.thetas - theta).argmin()))
        self.theta = float(sweep.thetas[self.t])
        self.systems, self.fixed = self._held(at)
        # a template's systems share the label before "[a=...]": one line each
        self.templates = [label.rsplit("[", 1)[0] if label.endswith("]") else label
                          for label in sweep.labels]

    def _checked_drawn(self, parameter, needed: int, independent: list[str]) -> list[str]:
        if parameter is None:
            return independent[:needed]
        drawn = [parameter] if isinstance(parameter, str) else list(parameter)
        if len(drawn) != needed or len(set(drawn)) != needed:
            raise SelectionError("parameter", f"give {needed} distinct parameter name"
                                              f"{'s' if needed > 1 else ''}, got {parameter!r}")
        unknown = [name for name in drawn if name not in self.names]
        if unknown:
            raise SelectionError("parameter", f"{', '.join(map(repr, unknown))} is not a parameter of "
                                              f"this sweep (its parameters: {', '.join(self.names)})")
        return drawn

    def _held(self, at) -> tuple[np.ndarray, dict[str, float]]:
        """Systems that have every drawn parameter, with the others at one value each."""
        at = dict(at or {})
        for name in at:
            if name not in self.names:
                raise SelectionError(name, f"not a parameter of this sweep (its parameters: "
                                           f"{', '.join(self.names)})")
            if name in self.drawn:
                raise SelectionError(name, "is drawn on an axis; it cannot be held fixed too")
        chosen = np.logical_and.reduce([np.isfinite(self.values[name]) for name in self.drawn])
        fixed = {}
        for name in self.names:
            if name in self.drawn:
                continue
            values = self.values[name]
            have = np.unique(values[chosen & np.isfinite(values)])
            if name not in at:
                continue
            value = _finite(name, at[name])
            if have.size == 0:
                raise SelectionError(name, "no system with the drawn parameters has it")
            fixed[name] = float(have[np.abs(have - value).argmin()])
            chosen &= values == fixed[name]
        return np.flatnonzero(chosen), fixed

    def groups(self, sweep: _Sweep) -> list[tuple[str, np.ndarray]]:
        """(legend label, systems sorted by the first drawn parameter) per value of the
        parameters not drawn, and per template."""
        x = self.values[self.drawn[0]]
        # a parameter the drawn ones fix (a loss "q" drawn against q) does not split the lines
        drawn = [self.values[name][self.systems] for name in self.drawn]
        others = [name for name in self.names if name not in self.drawn and name not in self.fixed
                  and not _copies(self.values[name][self.systems], drawn)]
        keys: dict[tuple, list[int]] = {}
        for s in self.systems:
            key = (self.templates[s],) + tuple(
                "" if not math.isfinite(self.values[name][s]) else self.values[name][s] for name in others)
            keys.setdefault(key, []).append(int(s))
        several_templates = len({key[0] for key in keys}) > 1
        groups = []
        for key, members in keys.items():
            parts = [f"{name} = {value:g}" for name, value in zip(others, key[1:]) if value != ""]
            label = ", ".join(([key[0]] if several_templates else []) + parts) or key[0]
            members = np.asarray(members)
            groups.append((label, members[np.argsort(x[members], kind="stable")]))
        return groups

    def note(self) -> str:
        held = ", ".join(f"{name} = {value:g}" for name, value in self.fixed.items())
        return f"θ = {self.theta:.4g}" + (f"; {held}" if held else "")


def _determined(values: np.ndarray, by: list[np.ndarray]) -> bool:
    """Whether ``values`` (one per system) is a function of the columns ``by`` (NaN a value too)."""
    def key(value) -> float | None:
        return None if math.isnan(value) else float(value)

    seen: dict[tuple, float | None] = {}
    for s, value in enumerate(values):
        point = tuple(key(column[s]) for column in by)
        if seen.setdefault(point, key(value)) != key(value):
            return False
    return True


def _copies(values: np.ndarray, by: list[np.ndarray]) -> bool:
    """Whether ``values`` varies, but only as a function of ``by``: the loss of a template's
    ``"loss": "q"`` copies q. (A parameter of one value is no copy: it names its lines.)"""
    return np.unique(values[np.isfinite(values)]).size > 1 and _determined(values, by)


def _independent(values: dict[str, np.ndarray]) -> list[str]:
    """The parameters, in order, without the copies of those before (``_copies``): those a
    figure may draw against each other."""
    kept: list[str] = []
    for name, column in values.items():
        if not _copies(column, [values[other] for other in kept]):
            kept.append(name)
    return kept


def _finite(name: str, given) -> float:
    try:
        value = math.nan if isinstance(given, bool) else float(given)
    except (TypeError, ValueError):
        value = math.nan
    if not math.isfinite(value):
        raise SelectionError(name, f"must be a finite number, got {given!r}")
    return value


def _axis_label(name: str) -> str:
    return "loss (drop probability)" if name == LOSS else f"plant parameter {name}"


def _parameter_axis(axes, name: str, values: np.ndarray, which: str = "x") -> None:
    """Label a parameter axis; log scale for values spaced geometrically."""
    values = np.unique(values[np.isfinite(values)])
    if _spans_decades(values):
        (axes.set_xscale if which == "x" else axes.set_yscale)("log")
        if values.size <= 12:  # the swept values as ticks: log's own labels crowd
            set_ticks = axes.set_xticks if which == "x" else axes.set_yticks
            set_ticks(values, [f"{value:g}" for value in values])
            set_ticks([], minor=True)
    (axes.set_xlabel if which == "x" else axes.set_ylabel)(_axis_label(name))


def _parametric(sweep: _Sweep, kind: str, theta, parameter, policy, at) -> Figure:
    chosen = _Parametric(sweep, kind, theta, parameter, at)
    if policy is not None and kind != "heatmap":
        raise SelectionError("policy", "only the heatmap draws one policy; 'parameter' draws them all")
    if kind == "heatmap":
        return _heatmap(sweep, chosen, policy)
    return _against_parameter(sweep, chosen)


def _against_parameter(sweep: _Sweep, chosen: _Parametric) -> Figure:
    name = chosen.drawn[0]
    title = f"J* and each law's excess against {name}"
    t = chosen.t
    done = sweep.done[:, t]
    if not done[chosen.systems].any():
        return _notice(sweep, title, f"{_NOTHING_DONE} at θ = {chosen.theta:.4g}")
    x = chosen.values[name]
    J, cost, se = sweep.get("J_opt")[:, t], sweep.get("cost")[:, t], sweep.get("cost_se")
    groups = chosen.groups(sweep)
    shown, note = groups[:MAX_GROUPS], ""
    if len(groups) > MAX_GROUPS:
        note = f"first {MAX_GROUPS} of {len(groups)} lines; hold the others fixed with their names"
    result = _new_figure(12.4, 5)
    left, right = _panels(result, 2)
    for rank, (label, members) in enumerate(shown):
        members = members[done[members]]
        left.plot(x[members], J[members], color=f"C{rank % 10}", marker=_SYSTEM_MARKERS[rank % 8],
                  markersize=4, linestyle=_SYSTEM_LINES[rank % 4], linewidth=1.5, label=label)
    left.set_title(f"J* (value iteration) at θ = {chosen.theta:.4g}", fontsize=10)
    left.set_ylabel("J*, optimal average scheduling cost")
    _parameter_axis(left, name, x[chosen.systems])
    left.grid(alpha=0.3, which="both")
    if len(shown) > 1:
        left.legend(fontsize=8, title=None if len(shown) == 1 else "held at", title_fontsize=8)

    label, members = shown[0]
    members = members[done[members]]
    excess, half = _excess_percent(cost[members], None if se is None else se[members, t], J[members])
    _excess_lines(right, sweep.policies, x[members], excess, half)
    view = _excess_view(excess, half)
    clipped = view is not None and _mark_off_scale(right, sweep.policies, x[members], excess, view)
    right.set_title("(J − J*) / J*" + (f", held at {label}" if len(shown) > 1 else ""), fontsize=10)
    right.yaxis.set_major_formatter(PercentFormatter(xmax=100, decimals=None))
    right.set_ylabel("Monte Carlo cost above J*; bars ±1 standard error", fontsize=9)
    _parameter_axis(right, name, x[chosen.systems])
    right.grid(alpha=0.3, which="both")
    handles, labels = right.get_legend_handles_labels()
    if clipped:
        handles.append(Line2D([], [], color="0.4", linestyle="none", marker="^"))
        labels.append("points beyond the view (noted under the panel)")
    result.legend(handles, labels, loc="outside right center", fontsize=9)
    _suptitle(result, sweep.heading(title, "; ".join(filter(None, [chosen.note(), note]))), fontsize=11)
    return result


def _edges(values: np.ndarray, log: bool) -> np.ndarray:
    """Cell edges around sorted centres: midpoints (geometric on a log axis)."""
    points = np.log(values) if log else values.astype(float)
    if points.size == 1:
        middle = np.array([points[0] - 0.5, points[0] + 0.5]) if not log else points[0] + np.array([-0.1, 0.1])
        return np.exp(middle) if log else middle
    inner = (points[1:] + points[:-1]) / 2
    edges = np.concatenate([[2 * points[0] - inner[0]], inner, [2 * points[-1] - inner[-1]]])
    return np.exp(edges) if log else edges


def _heatmap(sweep: _Sweep, chosen: _Parametric, policy: str | None) -> Figure:
    x_name, y_name = chosen.drawn
    title = f"J* and a law's excess over {x_name} and {y_name}"
    t = chosen.t
    done = sweep.done[:, t]
    if not done[chosen.systems].any():
        return _notice(sweep, title, f"{_NOTHING_DONE} at θ = {chosen.theta:.4g}")
    if policy is not None and policy not in sweep.policies:
        raise SelectionError("policy", f"{policy!r} is not a policy of this sweep "
                                       f"(its policies: {', '.join(sweep.policies)})")
    groups = chosen.groups(sweep)
    label, members = groups[0]
    x_all, y_all = chosen.values[x_name], chosen.values[y_name]
    xs, ys = np.unique(x_all[members]), np.unique(y_all[members])
    J, cost, se = sweep.get("J_opt")[:, t], sweep.get("cost")[:, t], sweep.get("cost_se")
    finished = members[done[members]]
    excess, _ = _excess_percent(cost[finished], None if se is None else se[finished, t], J[finished])
    if policy is None:
        medians = {p: np.nanmedian(excess[:, p]) for p, name in enumerate(sweep.policies)
                   if name != "voi" and np.isfinite(excess[:, p]).any()}
        p = min(medians, key=medians.get) if medians else 0
    else:
        p = sweep.policies.index(policy)
    grids = [np.full((xs.size, ys.size), np.nan) for _ in range(2)]
    i, j = np.searchsorted(xs, x_all[finished]), np.searchsorted(ys, y_all[finished])
    grids[0][i, j] = J[finished]
    grids[1][i, j] = excess[:, p]
    result = _new_figure(12.4, 5.2)
    panels = _panels(result, 2)
    logs = [_spans_decades(xs), _spans_decades(ys)]
    x_edges, y_edges = _edges(xs, logs[0]), _edges(ys, logs[1])
    captions = ("J* (value iteration)", f"(J − J*) / J* of {sweep.policies[p]}")
    for axes, grid, caption, cmap in zip(panels, grids, captions, ("viridis", "magma")):
        mesh = axes.pcolormesh(x_edges, y_edges, np.ma.masked_invalid(grid.T), cmap=cmap, shading="flat")
        bar = result.colorbar(mesh, ax=axes, shrink=0.9)
        bar.set_label(caption + (" (%)" if grid is grids[1] else ""))
        if grid.size <= ANNOTATED_CELLS:
            _annotate_cells(axes, mesh, xs, ys, grid, "{:.3g}" if grid is grids[0] else "{:+.2g}%")
        for which, (name, values, log) in enumerate(((x_name, xs, logs[0]), (y_name, ys, logs[1]))):
            if log:
                (axes.set_xscale if which == 0 else axes.set_yscale)("log")
            (axes.set_xlabel if which == 0 else axes.set_ylabel)(_axis_label(name))
        axes.set_xlim(x_edges[0], x_edges[-1])
        axes.set_ylim(y_edges[0], y_edges[-1])
        for values, set_ticks in ((xs, axes.set_xticks), (ys, axes.set_yticks)):
            if values.size <= 12:  # the swept values themselves, not round numbers between them
                set_ticks(values, [f"{value:g}" for value in values], minor=False)
                set_ticks([], minor=True)
        axes.set_title(caption, fontsize=10)
    notes = [chosen.note()]
    if len(groups) > 1:
        notes.append(label)
    if not done[members].all():
        notes.append("blank: cells not done")
    _suptitle(result, sweep.heading(title, "; ".join(notes)), fontsize=11)
    return result


def _spans_decades(values: np.ndarray) -> bool:
    """Whether sorted values are positive, span at least a decade, and are spaced more
    evenly on a log axis than on a linear one (1e-4, 3e-4, 1e-3, ...)."""
    if values.size < 2 or values.min() <= 0 or values.max() / values.min() < 10:
        return False
    if values.size == 2:
        return True

    def unevenness(points):
        steps = np.diff(points)
        return np.std(steps) / np.mean(steps)

    return bool(unevenness(np.log(values)) < unevenness(values))


def _annotate_cells(axes, mesh, xs, ys, grid, form: str) -> None:
    """Each finished cell's value, in black or white against its colour."""
    for i, x in enumerate(xs):
        for j, y in enumerate(ys):
            value = grid[i, j]
            if not np.isfinite(value):
                continue
            red, green, blue, _ = mesh.cmap(mesh.norm(value))
            light = 0.299 * red + 0.587 * green + 0.114 * blue > 0.5
            axes.text(x, y, form.format(value), ha="center", va="center", fontsize=7,
                      color="black" if light else "white")
