"""The channel figure of a sweep whose loops share a channel (docs/model.md section 9):
each scheduler's total regulation against the slots with the bound, and the budget curve."""
from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from service.figures.common import SelectionError, _Sweep, _new_figure, _notice, _suptitle
from storage.names import CHANNEL_DONE

_SCHEDULER_STYLE = {
    # (colour, marker, legend) of each channel scheduler (docs/model.md section 9)
    "voi_index": ("C0", "o", "VoI index: the m largest VoI send"),
    "largest_error": ("C1", "s", "largest error: the m largest e'Me send"),
    "round_robin": ("C5", "^", "round robin: m loops in turn"),
}
_TOTAL_REGULATION = "total regulation cost, all loops"


def _pending(sweep: _Sweep, title: str, what: str) -> Figure | None:
    """The notice of a channel not stored yet, failed (and why) or still to come; None once
    it is stored. ``what`` is what the figure would draw ("the channel")."""
    if bool(sweep.dataset[CHANNEL_DONE].values):
        return None
    failed = sweep.dataset.attrs.get("failed_channel") if sweep.dataset.attrs.get("status") == "failed" else None
    if failed:  # a retry runs with the status "running": the channel is then only pending
        return _notice(sweep, title, f"the channel failed ({str(failed).splitlines()[0]}); "
                                     "retrying the sweep computes it again")
    return _notice(sweep, title, f"{what} is not computed yet: it is once every "
                                 "system's solution is done")


def _channel(sweep: _Sweep) -> Figure:
    """Each scheduler's total regulation against slots with the bound; the budget curve."""
    dataset = sweep.dataset
    if CHANNEL_DONE not in dataset:
        raise SelectionError("kind", "'channel' draws the channel the loops share, and this sweep has "
                                     "none (a \"channel\" section in the sweep file gives one)")
    title = "many loops on one channel"
    notice = _pending(sweep, title, "the channel")
    if notice is not None:
        return notice
    slots = np.asarray(dataset["slots"].values, dtype=float)
    bound = sweep.get("channel_bound")
    cost, se = sweep.get("channel_cost"), sweep.get("channel_cost_se")
    policies = [str(policy) for policy in dataset["channel_policy"].values]
    result = _new_figure(12, 4.6)
    left, right = result.subplots(1, 2)
    # the schedulers side by side at each m, so that their bars do not cover each other
    offsets = 0.04 * (np.arange(len(policies)) - (len(policies) - 1) / 2)
    for p, policy in enumerate(policies):
        colour, marker, label = _SCHEDULER_STYLE.get(policy, (f"C{(p + 6) % 10}", "D", policy))
        left.errorbar(slots + offsets[p], cost[:, p], yerr=se[:, p], color=colour, marker=marker,
                      capsize=4, label=label)
    left.plot(slots, bound, color="k", linestyle="--", marker="_", markersize=18, markeredgewidth=2,
              label="lower bound: the budget solution at R = m")
    if "channel_joint" in dataset:  # the exact optimum of one slot (docs/model.md section 12)
        left.plot([1.0], [float(dataset["channel_joint"].values)], linestyle="none", marker="*", markersize=14,
                  color="k", label="the exact joint optimum of one slot")
    left.set_xticks(slots, [f"{m:g}" for m in slots])
    left.set_xlabel("m, slots (loops that may send in one step)")
    left.set_ylabel(_TOTAL_REGULATION)
    left.set_title("each scheduler against the bound (±1 se)")
    left.legend(fontsize=8)
    budgets = np.asarray(dataset["budget"].values, dtype=float)
    regulation, theta = sweep.get("channel_regulation"), sweep.get("channel_theta")
    right.plot(budgets, regulation, color="k", marker="o", label="least total regulation at budget R")
    for R, total, price in zip(budgets, regulation, theta):
        right.annotate(f"θ* = {price:.3g}", (R, total), xytext=(4, 4), textcoords="offset points",
                       fontsize=7, color="0.35")
    right.plot(slots, bound, linestyle="none", marker="D", markersize=8, markerfacecolor="none",
               markeredgecolor="k", markeredgewidth=1.5, label="the bound for m slots (R = m)")
    right.set_xlabel("R, average transmissions a step (all loops together)")
    right.set_ylabel(_TOTAL_REGULATION)
    right.set_title("the budget curve, at the price θ*(R) of each budget")
    right.legend(fontsize=8)
    # costs over decades (a tight budget against a loose one): a log axis, unless a bound
    # is 0 (m >= N lossless loops), which only a linear one can show
    drawn = np.concatenate([cost.ravel(), bound, regulation,
                            [float(dataset["channel_joint"].values)] if "channel_joint" in dataset else []])
    for axes in (left, right):
        if np.all(drawn[np.isfinite(drawn)] > 0):
            axes.set_yscale("log")
        else:
            axes.set_ylim(bottom=0)
    loops = ", ".join(f"'{label}'" for label in sweep.labels)
    _suptitle(result, sweep.heading(f"{len(sweep.labels)} loops on one channel ({loops})"), fontsize=12)
    return result
