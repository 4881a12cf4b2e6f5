"""The excess figure: each law's Monte Carlo cost relative to J*, zoomed on the best laws,
with a row of every law when one lies beyond; and the excess arithmetic and axes the
parameter figure shares."""
from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import FuncFormatter, PercentFormatter
from matplotlib.transforms import ScaledTranslation

from service.figures.common import MAX_PANELS, _NOTHING_DONE, _Sweep, _new_figure, _notice, _policy_style, _suptitle

EXCESS_FOCUS = 3
"""At most this many policies, best first by median excess over J*, set the excess y range."""

EXCESS_REACH = 3.0
"""A third policy sets the excess range only within this many times the second's gap."""

EXCESS_MIN_SPAN = 0.5
"""The narrowest excess y range, in percentage points, so noise is not blown up to fill it."""


def _excess(sweep: _Sweep, system: int | None, theta: float | None) -> Figure:
    title = "Monte Carlo cost relative to J* per policy against θ"
    systems, note = sweep.systems(system, MAX_PANELS)
    if not sweep.done[systems].any():
        return _notice(sweep, title, _NOTHING_DONE)
    cost, se, J = sweep.get("cost"), sweep.get("cost_se"), sweep.get("J_opt")
    drawn = []
    for s in systems:
        finished = sweep.done[s]
        excess, half = _excess_percent(cost[s, finished], None if se is None else se[s, finished],
                                       J[s, finished])
        drawn.append((s, sweep.thetas[finished], excess, half, _excess_view(excess, half)))
    # A law beyond the zoom of the best ones gets a second row, which shows every law.
    overview = any(view is not None and _beyond(excess, view) for *_, excess, _, view in drawn)
    result = _new_figure(5.6 * len(systems) + 2.6, 8.4 if overview else 5)
    grid = result.subplots(2 if overview else 1, len(systems), squeeze=False, sharex="col",
                           height_ratios=[3, 2] if overview else None)
    for column, (s, thetas, excess, half, view) in enumerate(drawn):
        zoom = grid[0, column]
        _excess_lines(zoom, sweep.policies, thetas, excess, half)
        zoom.set_title(f"system '{sweep.labels[s]}'", fontsize=10)
        if view is not None:
            zoom.set_ylim(*view)
        if overview:
            every = grid[1, column]
            every.set_label("every law")
            _excess_lines(every, sweep.policies, thetas, excess, half)
            _every_law_axis(every, excess, half, view)
        zoom.yaxis.set_major_formatter(PercentFormatter(xmax=100, decimals=None))
        for axes in grid[:, column]:
            sweep.theta_axis(axes)
            axes.grid(alpha=0.3, which="both")
        if overview:  # the theta axis once, under the lower panel; its ticks on both
            zoom.set_xlabel("")
            zoom.tick_params(labelbottom=True)
    zoom_label = "(J − J*) / J*, Monte Carlo cost above J*\nat each policy's best parameter; bars ±1 standard error"
    if overview:
        zoom_label = "(J − J*) / J*, the best laws\n(zoom: the shaded band below); bars ±1 se"
        grid[1, 0].set_ylabel("(J − J*) / J*, every law\n(symmetric log scale)", fontsize=9)
    grid[0, 0].set_ylabel(zoom_label, fontsize=9)
    handles, labels = grid[0, 0].get_legend_handles_labels()
    result.legend(handles, labels, loc="outside right center", fontsize=9)
    _suptitle(result, sweep.heading(title, note), fontsize=11)
    return result


def _excess_lines(axes, policies, thetas, excess, half) -> None:
    """Each policy's excess over J* with its error bars, and J* as the line at 0."""
    axes.axhline(0, color="black", linestyle="--", linewidth=1.2, label="J* (value iteration)")
    for p, policy in enumerate(policies):
        color, label = _policy_style(policy, p)
        axes.errorbar(thetas, excess[:, p], yerr=half[:, p], color=color, marker="o",
                      markersize=3, linewidth=1.5, elinewidth=1, capsize=3, label=label,
                      zorder=3 if policy == "voi" else 2)


def _beyond(excess: np.ndarray, view: tuple[float, float]) -> bool:
    """Whether any point lies outside the y range ``view``."""
    low, high = view
    return bool(((excess < low) | (excess > high)).any())


def _every_law_axis(axes, excess, half, view) -> None:
    """A y axis that holds every law: linear over the zoom's range (shaded), log beyond."""
    low, high = view
    linear = max(abs(low), abs(high))
    axes.set_yscale("symlog", linthresh=linear, linscale=1.5)
    axes.axhspan(low, high, color="0.5", alpha=0.12, linewidth=0, zorder=0)
    bars = np.nan_to_num(half, nan=0.0)
    top = max(high, float(np.nanmax(excess + bars)))
    bottom = min(low, float(np.nanmin(excess - bars)))
    # room beyond the extremes: a share of the zoom's range in it, a factor beyond it
    axes.set_ylim(bottom * 1.3 if bottom < -linear else bottom - 0.08 * (high - low),
                  top * 1.3 if top > linear else top + 0.08 * (high - low))
    # 1-2-5 ticks: symlog's own are powers of ten only, too few over a decade or two
    nice = [m * 10.0**k for k in range(-3, 5) for m in (1, 2, 5)]
    ticks = [0.0] + [v for v in nice if linear / 2 <= v <= top] \
        + [-v for v in nice if linear / 2 <= v <= -bottom]
    axes.set_yticks(sorted(ticks))
    axes.set_yticks([], minor=True)
    axes.yaxis.set_major_formatter(FuncFormatter(lambda value, _: f"{value:g}%".replace("-", "−")))


def _excess_percent(cost, se, J):
    """(cost - J*) / J* and se / J* in percent; NaN where either is undefined.

    Parameters
    ----------
    cost : ndarray, shape (T, P)
    se : ndarray, shape (T, P), or None
    J : ndarray, shape (T,)

    Returns
    -------
    excess, half : ndarray, shape (T, P)
        The relative excess and its error bar's half-width (NaN: no bar).
    """
    reference = J[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        excess = 100 * (cost - reference) / reference
        half = np.full_like(excess, np.nan) if se is None else 100 * se / np.abs(reference)
    excess[~np.isfinite(excess)] = np.nan
    half[~np.isfinite(half)] = np.nan
    return excess, half


def _excess_view(excess: np.ndarray, half: np.ndarray) -> tuple[float, float] | None:
    """The y range that shows the best policies, their error bars and zero; None if empty.

    A bad law may lie tens of percent above J*: a range that held it would flatten the
    tenths of a percent that separate the good ones. Policies are ranked by their median
    excess over the finished theta. The best two are always shown, and the next ones, up
    to ``EXCESS_FOCUS`` in all, while their median stays within ``EXCESS_REACH`` times
    the second's distance from the best (at least ``EXCESS_MIN_SPAN``).
    """
    drawn = np.isfinite(excess).any(axis=0)
    if not drawn.any():
        return None
    medians = np.nanmedian(excess[:, drawn], axis=0)
    order = np.argsort(medians, kind="stable")
    reach = EXCESS_REACH * max(EXCESS_MIN_SPAN, medians[order[1]] - medians[order[0]]) \
        if order.size > 1 else 0.0
    focus = [rank for number, rank in enumerate(order[:EXCESS_FOCUS])
             if number < 2 or medians[rank] - medians[order[0]] <= reach]
    columns = np.flatnonzero(drawn)[focus]
    points, bars = excess[:, columns], np.nan_to_num(half[:, columns], nan=0.0)
    low = min(0.0, float(np.nanmin(points - bars)))
    high = max(0.0, float(np.nanmax(points + bars)))
    if high - low < EXCESS_MIN_SPAN:
        middle = (low + high) / 2
        low, high = middle - EXCESS_MIN_SPAN / 2, middle + EXCESS_MIN_SPAN / 2
    margin = 0.08 * (high - low)
    return low - margin, high + margin


def _mark_off_scale(axes, policies, thetas, excess, view) -> bool:
    """Clip the y axis to ``view``; arrows at its edge and a note for each point beyond.

    Arrows of policies off scale at the same theta sit side by side, and the notes go
    under the panel's theta label, where they cover no data. True when any point is
    beyond the view.
    """
    low, high = view
    axes.set_ylim(low, high)
    off_scale = [p for p in range(len(policies))
                 if ((excess[:, p] > high) | (excess[:, p] < low)).any()]
    for row, p in enumerate(off_scale):
        policy, values = policies[p], excess[:, p]
        above, below = values > high, values < low
        outside = above | below
        color, _ = _policy_style(policy, p)
        for beyond, y, inward, marker in ((above, 1.0, -1, "^"), (below, 0.0, 1, "v")):
            if beyond.any():
                # just inside the edge (half a marker in), beside the others at this theta
                beside = ScaledTranslation((row - (len(off_scale) - 1) / 2) * 7 / 72,
                                           inward * 4 / 72, axes.figure.dpi_scale_trans)
                axes.plot(thetas[beyond], np.full(int(beyond.sum()), y), linestyle="none",
                          marker=marker, markersize=7, color=color, clip_on=False, zorder=4,
                          transform=axes.get_xaxis_transform() + beside,
                          label=f"_off scale {policy}")
        least, most = (f"{value:+.3g}%" for value in (values[outside].min(), values[outside].max()))
        extent = least if least == most else f"{least} to {most}"
        drawn = int(np.isfinite(values).sum())
        count = "" if outside.sum() == drawn else f" {int(outside.sum())} of {drawn} points"
        axes.annotate(f"{'▲' if above.any() else '▼'} {policy}:{count} off scale ({extent})",
                      xy=(0, 0), xycoords=("axes fraction", axes.xaxis.label),
                      xytext=(0, -3 - 11 * row), textcoords="offset points",
                      ha="left", va="top", fontsize=8, color=color)
    return bool(off_scale)
