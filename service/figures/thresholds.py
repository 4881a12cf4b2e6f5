"""The thresholds figure: the best eta of each threshold family against theta, with the
e'Me interval of the VoI law's boundary beside the quadratic one (docs/model.md section 7)."""
from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from service.figures.common import (_NOTHING_DONE, _POLICY_STYLE, _SYSTEM_LINES, _SYSTEM_MARKERS, _Sweep, _new_figure,
                                    _notice, _panels, _suptitle)
from workers.monte_carlo import FAMILIES

THRESHOLD_POLICIES = FAMILIES
"""The threshold families of the paper's figure 2, in its order."""

_THRESHOLD_AXIS = {
    "quadratic": "η of quadratic (send when e'Me ≥ η)",
    "norm_Ae": "η of norm_Ae (send when ‖Ae‖ ≥ η)",
    "norm_e": "η of norm_e (send when ‖e‖ ≥ η)",
}


def _thresholds(sweep: _Sweep, system: int | None, theta: float | None) -> Figure:
    title = "best thresholds against θ"
    families = [policy for policy in THRESHOLD_POLICIES if policy in sweep.policies]
    if not families:
        return _notice(sweep, title, "this sweep has none of the threshold policies "
                                     + ", ".join(THRESHOLD_POLICIES))
    systems, _ = sweep.systems(system)
    if not sweep.done[systems].any():
        return _notice(sweep, title, _NOTHING_DONE)
    param = sweep.get("param")
    eta_low, eta_high = sweep.get("eta_low"), sweep.get("eta_high")
    result = _new_figure(4.6 * len(families) + 0.6, 4.6)
    panels = _panels(result, len(families))
    for axes, family in zip(panels, families):
        p = sweep.policies.index(family)
        for rank, s in enumerate(systems):
            finished = sweep.done[s]
            thetas = sweep.thetas[finished]
            color = f"C{rank % 10}"
            label = sweep.labels[s] if len(systems) > 1 else f"best η of {family}"
            axes.plot(thetas, param[s, finished, p], color=color,
                      linestyle=_SYSTEM_LINES[rank % len(_SYSTEM_LINES)],
                      marker=_SYSTEM_MARKERS[rank % len(_SYSTEM_MARKERS)], markersize=4, label=label)
            if family == "quadratic" and eta_low is not None and eta_high is not None:
                low, high = eta_low[s, finished], eta_high[s, finished]
                shown = np.isfinite(low) & np.isfinite(high)
                axes.fill_between(thetas[shown], low[shown], high[shown], color=color, alpha=0.15,
                                  linewidth=0, label="VoI boundary's e'Me range"
                                  + (f" ({sweep.labels[s]})" if len(systems) > 1 else ""))
        if family == "quadratic" and "greedy" in sweep.policies:
            axes.plot(sweep.thetas, sweep.thetas, color="0.5", linestyle=":", linewidth=1,
                      label="greedy: η = θ")
        axes.set_title(_POLICY_STYLE[family][1], fontsize=10)
        sweep.theta_axis(axes)
        axes.set_ylabel(_THRESHOLD_AXIS[family])
        axes.set_ylim(bottom=0)
        axes.grid(alpha=0.3)
        axes.legend(fontsize=8)
    _suptitle(result, sweep.heading(title, "each the minimum of its search curve"), fontsize=11)
    return result
