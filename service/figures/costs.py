"""The cost figures of every sweep: J per law against theta (costs), regulation against
rate with the search curves (tradeoff), and the distortion-transmission frontier
(docs/model.md sections 7 and 11)."""
from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from service.figures.common import (MAX_PANELS, _NOTHING_DONE, _Sweep, _new_figure, _notice, _panels, _policy_style,
                                    _suptitle)

LOG_SPAN = 10.0
"""The frontier's axes are logarithmic where their values span more than this factor."""


def _costs(sweep: _Sweep, system: int | None, theta: float | None) -> Figure:
    title = "average cost J per policy against θ"
    systems, note = sweep.systems(system, MAX_PANELS)
    if not sweep.done[systems].any():
        return _notice(sweep, title, _NOTHING_DONE)
    cost, spread, J = sweep.get("cost"), sweep.get("cost_std"), sweep.get("J_opt")
    result = _new_figure(5.6 * len(systems) + 2.4, 5)
    panels = _panels(result, len(systems))
    for axes, s in zip(panels, systems):
        finished = sweep.done[s]
        thetas = sweep.thetas[finished]
        for p, policy in enumerate(sweep.policies):
            color, label = _policy_style(policy, p)
            mean = cost[s, finished, p]
            axes.plot(thetas, mean, color=color, marker="o", markersize=3, linewidth=1.5, label=label)
            if spread is not None:
                std = spread[s, finished, p]
                axes.fill_between(thetas, mean - std, mean + std, color=color, alpha=0.15, linewidth=0)
        if J is not None:
            axes.plot(thetas, J[s, finished], color="black", linestyle="--", linewidth=1.5,
                      marker="x", markersize=4, label="J* (value iteration)")
        axes.set_title(f"system '{sweep.labels[s]}'", fontsize=10)
        sweep.theta_axis(axes)
        axes.grid(alpha=0.3)
    panels[0].set_ylabel("average cost J = θ·rate + regulation (Ψ = base + J)\n"
                         "Monte Carlo at each policy's best parameter", fontsize=9)
    handles, labels = panels[0].get_legend_handles_labels()
    if spread is not None:
        handles.append(Line2D([], [], color="0.6", linewidth=8, alpha=0.4))
        labels.append("±1 std of one run's average")
    result.legend(handles, labels, loc="outside right center", fontsize=9)
    _suptitle(result, sweep.heading(title, note), fontsize=11)
    return result



def _tradeoff(sweep: _Sweep, system: int | None, theta: float | None) -> Figure:
    title = "regulation against transmission rate per policy"
    systems, note = sweep.systems(system, MAX_PANELS)
    if not sweep.done[systems].any():
        return _notice(sweep, title, _NOTHING_DONE)
    rate, regulation = sweep.get("rate"), sweep.get("regulation")
    curve_param, curve_rate, curve_regulation = (
        sweep.get(name) for name in ("curve_param", "curve_rate", "curve_regulation"))
    has_curves = all(curve is not None for curve in (curve_param, curve_rate, curve_regulation))
    result = _new_figure(5.6 * len(systems) + 3.2, 5)
    panels = _panels(result, len(systems))
    for axes, s in zip(panels, systems):
        finished = sweep.done[s]
        points = rate[s, finished], regulation[s, finished]
        for p, policy in enumerate(sweep.policies):
            color, label = _policy_style(policy, p)
            zorder = 3 if policy == "voi" else 2  # the optimal law stays on top
            curve = None
            if has_curves:
                curve = _search_curve(curve_param[s, finished, p], curve_rate[s, finished, p],
                                      curve_regulation[s, finished, p])
            points_rate, points_regulation = points[0][:, p], points[1][:, p]
            if curve is not None:
                axes.plot(*curve, color=color, linewidth=1.5, alpha=0.9, zorder=zorder)
                axes.plot(points_rate, points_regulation, color=color, linestyle="none", zorder=zorder,
                          marker="o", markersize=5, markeredgecolor="white", markeredgewidth=0.5)
            else:
                # no parameter curve: the points at successive theta trace the trade-off
                order = np.argsort(points_rate)
                axes.plot(points_rate[order], points_regulation[order], color=color, zorder=zorder,
                          linestyle="--", linewidth=1.2, marker="o", markersize=5,
                          markeredgecolor="white", markeredgewidth=0.5)
            axes.plot([], [], color=color, marker="o", linewidth=1.5, label=label)
        axes.set_title(f"system '{sweep.labels[s]}'", fontsize=10)
        axes.set_xlabel("transmission rate (average of δ)")
        # log: the regulation cost spans decades between rate 1 and the sparsest laws
        axes.set_yscale("log", nonpositive="mask")
        top = _regulation_ceiling(points[1])
        if top is not None:
            # the search curves run on to rates no theta of the sweep chooses (an unstable
            # A makes long periods cost orders of magnitude more): keep the chosen region
            axes.set_ylim(top=top)
        axes.set_xlim(0, _rate_extent(axes, top))
        axes.grid(alpha=0.3, which="both")
    panels[0].set_ylabel("regulation cost: average of (1 − δ) e'Me\n(stage-cost split, "
                         "J = θ·rate + regulation)")
    handles, labels = panels[0].get_legend_handles_labels()
    handles += [Line2D([], [], color="0.4", linewidth=1.5),
                Line2D([], [], color="0.4", linestyle="none", marker="o"),
                Line2D([], [], color="0.4", linestyle="--")]
    labels += ["search curve (renewal; exact for periodic)",
               "best parameter at each θ (Monte Carlo)",
               "no parameter: joined across θ"]
    result.legend(handles, labels, loc="outside right center", fontsize=9)
    _suptitle(result, sweep.heading(title, note), fontsize=11)
    return result



def _frontier(sweep: _Sweep, system: int | None, theta: float | None) -> Figure:
    title = "the frontier: regulation against attempt rate"
    systems, note = sweep.systems(system, MAX_PANELS)
    if not sweep.done[systems].any():
        return _notice(sweep, title, _NOTHING_DONE)
    rate, regulation, se = sweep.get("rate"), sweep.get("regulation"), sweep.get("cost_se")
    rate_opt, regulation_opt = sweep.get("rate_opt"), sweep.get("regulation_opt")
    result = _new_figure(5.6 * len(systems) + 3.2, 5)
    panels = _panels(result, len(systems))
    for axes, s in zip(panels, systems):
        finished = sweep.done[s]
        xs, ys = [], []
        if rate_opt is not None and regulation_opt is not None:
            r, d = rate_opt[s, finished], regulation_opt[s, finished]
            order = np.argsort(r)
            axes.plot(r[order], d[order], color="black", linewidth=1.8, marker="x", markersize=4, zorder=4,
                      label="optimal law D*(r) (value iteration)")
            xs.append(r)
            ys.append(d)
        for p, policy in enumerate(sweep.policies):
            color, label = _policy_style(policy, p)
            r, d = rate[s, finished, p], regulation[s, finished, p]
            error = None if se is None else se[s, finished, p]
            axes.errorbar(r, d, yerr=error, color=color, linestyle="none", marker="o", markersize=4,
                          capsize=2, elinewidth=1, zorder=3 if policy == "voi" else 2, label=label)
            xs.append(r)
            ys.append(d)
        for values, scale in ((np.concatenate(xs), axes.set_xscale), (np.concatenate(ys), axes.set_yscale)):
            shown = values[np.isfinite(values) & (values > 0)]
            if shown.size and shown.max() > LOG_SPAN * shown.min():
                scale("log", nonpositive="mask")
        axes.set_title(f"system '{sweep.labels[s]}'", fontsize=10)
        axes.set_xlabel("attempt rate (average of δ)")
        axes.grid(alpha=0.3, which="both")
    panels[0].set_ylabel("regulation cost: average of (1 − δ) e'Me\n(J = θ·rate + regulation)")
    handles, labels = panels[0].get_legend_handles_labels()
    result.legend(handles, labels, loc="outside right center", fontsize=9)
    at = "at each target rate" if sweep.by_rate else "at each θ's best parameter"
    _suptitle(result, sweep.heading(title, note or f"laws {at}, ±1 standard error"), fontsize=11)
    return result


def _search_curve(param, rate, regulation):
    """A policy's search curve, (rate, regulation) in the order of its parameter, or None.

    Parameters
    ----------
    param, rate, regulation : ndarray, shape (T, K)
        The finished cells' copies. The renewal and periodic curves do not depend on
        theta, so every cell holds the same curve: the first cell that has one is drawn.
    """
    for cell_param, cell_rate, cell_regulation in zip(param, rate, regulation):
        keep = np.isfinite(cell_param) & np.isfinite(cell_rate) & np.isfinite(cell_regulation)
        if keep.any():
            order = np.argsort(cell_param[keep])
            return cell_rate[keep][order], cell_regulation[keep][order]
    return None


def _regulation_ceiling(regulation: np.ndarray) -> float | None:
    """A top for the trade-off's log axis: a few times the largest best-point regulation."""
    finite = regulation[np.isfinite(regulation) & (regulation > 0)]
    return float(4 * finite.max()) if finite.size else None


def _rate_extent(axes, top: float | None) -> float:
    """The largest rate drawn with a regulation that a log axis shows below ``top``."""
    extent = 0.0
    for line in axes.get_lines():
        rate, regulation = (np.asarray(values, dtype=float) for values in line.get_data())
        shown = np.isfinite(rate) & (regulation > 0) & (regulation <= (top or np.inf))
        if shown.any():
            extent = max(extent, float(rate[shown].max()))
    return min(1.02, 1.05 * extent) if extent > 0 else 1.02
