"""The joint figure of a channel with ``joint``: the exact optimum's law of one slot over
the plane of the two loops' errors (docs/model.md section 12), as the dataset stores it
(``channel_joint_law`` over ``joint_s1``, ``joint_s2``), with voi_index's switching curve
(the 0 level of ``channel_joint_voi_switch``) over it.

The dataset stores the law at theta = 0 only: the channel's one slot is free and used
every step, so some loop always sends there. The figure says so in its title, and refuses a
theta other than 0 (``SelectionError`` naming theta) rather than draw the law of theta = 0
under it."""
from __future__ import annotations

import numpy as np
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from service.figures.channel import _pending
from service.figures.common import SelectionError, _Sweep, _new_figure, _suptitle
from storage.names import CHANNEL_JOINT_LAW, JOINT_DIMS

_LAW = next(iter(CHANNEL_JOINT_LAW))
_COLOURS = ("0.92", "#4c72b0", "#dd8452")
"""nobody, loop 1, loop 2: the colours of docs/img/joint-law.png."""


def _stored_theta(theta: float | None) -> None:
    """Refuse a theta other than the stored law's (``SelectionError`` naming theta)."""
    if theta is not None and theta != 0:
        raise SelectionError("theta", f"the joint law is stored at theta = 0 only (the channel's free slot, used "
                                      f"every step), not at {theta:g}; the joint figure draws it without theta "
                                      f"or at theta=0")


def _joint(sweep: _Sweep, theta: float | None = None) -> Figure:
    """The joint law at theta = 0: which loop sends at each (e1, e2) of the plane, in noise sd."""
    dataset = sweep.dataset
    if _LAW not in dataset:
        raise SelectionError("kind", "'joint' draws the joint law of one slot, and this sweep has none "
                                     "(a channel of two systems with \"joint\": true gives it)")
    _stored_theta(theta)
    title = "the joint law of one slot at θ = 0"
    notice = _pending(sweep, title, "the joint law")
    if notice is not None:
        return notice
    law = np.asarray(dataset[_LAW].transpose(*JOINT_DIMS).values)
    s1, s2 = (np.asarray(dataset[dim].values, dtype=float) for dim in JOINT_DIMS)
    first, second = sweep.labels[:2]
    result = _new_figure(7.2, 6.4)
    axes = result.add_subplot()
    # arrays are (s1, s2); images want rows along the second
    axes.pcolormesh(s1, s2, law.T, cmap=ListedColormap(_COLOURS), vmin=-0.5, vmax=2.5, shading="nearest",
                    rasterized=True)
    switch = sweep.get("channel_joint_voi_switch")
    curve = switch is not None and np.nanmin(switch) < 0 < np.nanmax(switch)
    if curve:  # voi_index sends loop 1 where VoI_1 - VoI_2 > 0: its switching curve is the 0 level
        axes.contour(s1, s2, switch.T, levels=[0.0], colors="k", linewidths=1.2)
    axes.set_xlabel(f"e1 / sd(ξ1), loop 1 '{first}' (along its most-weighted axis)")
    axes.set_ylabel(f"e2 / sd(ξ2), loop 2 '{second}' (along its most-weighted axis)")
    axes.set_aspect("equal")
    handles = [Patch(color=_COLOURS[1], label=f"loop 1 '{first}' sends"),
               Patch(color=_COLOURS[2], label=f"loop 2 '{second}' sends")]
    if np.any(law == 0):
        handles.append(Patch(color=_COLOURS[0], label="nobody sends"))
    if curve:
        handles.append(Line2D([], [], color="k", linewidth=1.2, label="voi_index's switch at θ*(1)"))
    axes.legend(handles=handles, loc="lower right", fontsize=8, framealpha=0.95)
    notes = []
    if "channel_joint" in dataset:
        notes.append(f"J_joint = {float(dataset['channel_joint'].values):.5g}")
    notes.append("θ = 0: the slot is free and used every step (some loop always sends)")
    axes.set_title("; ".join(notes), fontsize=9)
    _suptitle(result, sweep.heading(f"{title}, '{first}' and '{second}'"), fontsize=11)
    return result
