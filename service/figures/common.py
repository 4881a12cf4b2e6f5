"""What every figure shares: the dataset's parts they read (``_Sweep``), the selection
of a system and a theta, the refusal (``SelectionError``), and the styles and canvas of
every figure."""
from __future__ import annotations

import math
import numbers

import numpy as np
import xarray as xr
from matplotlib.figure import Figure

from storage.names import RATE, RATE_POLICY, cell_dim

MAX_PANELS = 4
"""Systems drawn side by side when none is selected; select one to see any other."""

DPI = 110
"""Pixels per inch of every PNG."""

_POLICY_STYLE = {
    # One colour per policy in every figure.
    "voi": ("C0", "VoI law: VoI(e) ≥ 0"),
    "quadratic": ("C1", "quadratic: e'Me ≥ η"),
    "greedy": ("C2", "greedy: e'Me ≥ θ"),
    "norm_Ae": ("C3", "norm: ‖Ae‖ ≥ η"),
    "norm_e": ("C4", "norm: ‖e‖ ≥ η"),
    "periodic": ("C5", "periodic: every N-th step"),
    "voi_lossless": ("C6", "VoI law of a lossless link at θ/(1 − loss)"),
}
_SYSTEM_LINES = ("-", "--", "-.", ":")
_SYSTEM_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")
_THETA_AXIS = "θ, price of one transmission"
_RATE_AXIS = "target attempt rate (θ is each cell's price that meets it)"
_NOTHING_DONE = "no finished cells yet"


class SelectionError(ValueError):
    """A plot request names an unknown kind, system, theta, parameter or policy.

    Attributes
    ----------
    field : str
        The argument at fault ("kind", "system", "theta", "parameter", "policy", or
        the name of a parameter held fixed), for the REST layer's problem report.
    """

    def __init__(self, field: str, message: str):
        self.field = field
        super().__init__(f"{field}: {message}")


def _system_index(dataset: xr.Dataset, system) -> int | None:
    if system is None:
        return None
    labels = [str(label) for label in dataset["system"].values]
    if isinstance(system, numbers.Integral) and not isinstance(system, bool):
        if 0 <= system < len(labels):
            return int(system)
        raise SelectionError("system", f"position {system} outside 0..{len(labels) - 1}")
    if isinstance(system, str) and system in labels:
        return labels.index(system)
    known = ", ".join(repr(label) for label in labels)
    raise SelectionError("system", f"{system!r} is not a system of this sweep (known: {known})")


def _checked_theta(theta) -> float | None:
    if theta is None:
        return None
    try:
        value = float(theta)
    except (TypeError, ValueError):
        value = math.nan
    if isinstance(theta, bool) or not math.isfinite(value):
        raise SelectionError("theta", f"must be a finite number, got {theta!r}")
    return value


class _Sweep:
    """The parts of a dataset the figures read, loaded once (small arrays only)."""

    def __init__(self, dataset: xr.Dataset):
        self.by_rate = cell_dim(dataset.dims) == RATE
        if self.by_rate:
            # drawn along its target rates as a sweep by theta is along theta: the cell dim
            # takes theta's place, and each law's rate its name (``rate`` is the dim)
            (law_rate,) = RATE_POLICY
            dataset = dataset.rename({"theta": "price"}).rename({RATE: "theta"}).rename({law_rate: "rate"})
        self.dataset = dataset
        self.name = str(dataset.attrs.get("name") or "sweep")
        self.labels = [str(label) for label in dataset["system"].values]
        self.thetas = np.asarray(dataset["theta"].values, dtype=float)
        self.policies = [str(policy) for policy in dataset["policy"].values]
        self.done = np.asarray(dataset["done"].values, dtype=bool)

    def get(self, name: str) -> np.ndarray | None:
        """A variable's values as floats, or None when the dataset lacks it."""
        if name not in self.dataset:
            return None
        return np.asarray(self.dataset[name].values, dtype=float)

    def systems(self, selected: int | None, cap: int | None = None) -> tuple[list[int], str]:
        """The systems to draw and a note when some were left out."""
        if selected is not None:
            return [selected], ""
        indices = list(range(len(self.labels)))
        if cap is None or len(indices) <= cap:
            return indices, ""
        return indices[:cap], f"first {cap} of {len(indices)} systems; select one with system="

    def progress(self) -> str:
        return f"{int(self.done.sum())} of {self.done.size} cells done"

    def heading(self, title: str, note: str = "") -> str:
        """A suptitle: the sweep's name, the figure's title, and how far the sweep is."""
        notes = [note] if note else []
        if not self.done.all():
            notes.append(self.progress())
        return f"{self.name}: {title}" + (f" ({'; '.join(notes)})" if notes else "")

    def theta_axis(self, axes) -> None:
        """Label a theta axis and span the whole sweep, finished or not."""
        low, high = self.thetas[0], self.thetas[-1]
        margin = 0.04 * (high - low) if high > low else 0.1 * abs(high) or 0.1
        axes.set_xlim(low - margin, high + margin)
        axes.set_xlabel(_RATE_AXIS if self.by_rate else _THETA_AXIS)


# --- drawing helpers ---------------------------------------------------------------

def _new_figure(width: float, height: float) -> Figure:
    return Figure(figsize=(round(width, 1), round(height, 1)), dpi=DPI, layout="constrained")


def _suptitle(result: Figure, heading: str, *, fontsize: float) -> None:
    """The figure's title, wrapped to the figure's width: a figure of one narrow panel
    would clip a long heading at both edges (constrained layout makes room for the lines)."""
    result.suptitle(heading, fontsize=fontsize, wrap=True)


def _notice(sweep: _Sweep, title: str, message: str) -> Figure:
    """A figure that says why there is nothing to draw."""
    result = _new_figure(7, 4)
    axes = result.add_subplot()
    axes.set_axis_off()
    _suptitle(result, f"{sweep.name}: {title}", fontsize=12)
    result.text(0.5, 0.5, message, ha="center", va="center", fontsize=13, wrap=True)
    result.text(0.5, 0.38, sweep.progress(), ha="center", va="center", fontsize=10, color="0.4")
    return result


def _policy_style(policy: str, position: int) -> tuple[str, str]:
    if policy in _POLICY_STYLE:
        return _POLICY_STYLE[policy]
    return f"C{(len(_POLICY_STYLE) + position) % 10}", policy


def _panels(result: Figure, count: int, *, sharey: bool = False):
    grid = result.subplots(1, count, squeeze=False, sharey=sharey)
    return list(grid[0])
