"""The paper's four figures (docs/model.md section 7) and a fifth, drawn from a sweep's dataset.

``KINDS`` names them:

``value``
    h and E h(Ae + xi) over the grid of one (system, theta) cell, with contours and the
    send boundary VoI = 0. Curves for n = 1; for n = 3 the slice through the middle
    of e_2 (e_2 = 0 for a symmetric grid); for n = 4 the slice through the two axes that
    carry the most of e'Me over the cell's box, the others at their middle. The title
    names the slice. Each system is drawn on its own n axes: in a sweep of mixed sizes,
    without the padding.
``thresholds``
    The best threshold eta of quadratic, norm_Ae and norm_e (those in the sweep)
    against theta, one panel per family and one line per system, with the e'Me
    interval of the VoI law's boundary beside the quadratic one.
``costs``
    The Monte Carlo cost J against theta per policy, shaded +-1 cost_std (the spread
    of one run's average cost over ``horizon`` steps: over trials for runs from e = 0,
    from the renewal variance otherwise), with J* from value iteration as the reference.
``tradeoff``
    Regulation cost against transmission rate per policy: the search curves and the
    best-parameter point at each theta. Regulation is the stage-cost split, the
    average of (1 - delta) e'Me, so that J = theta * rate + regulation.
``excess``
    Each policy's Monte Carlo cost relative to J*, (J - J*) / J* in percent, against
    theta, with +-1 standard error bars and J* as the line at 0. The y range is chosen
    for the best two or three policies (``EXCESS_FOCUS``, ``EXCESS_REACH``), so that
    tenths of a percent between good laws stay readable. When a point lies beyond it, a
    second row draws every law on a symmetric log axis, linear over the zoom's range
    (shaded there), so that every law the legend names can be seen.

``parameter``
    For a sweep with templates (``PARAMETER_KINDS``): J* against one plant parameter
    at one theta, a line per value of the other parameters, and beside it each law's
    excess over J* (as in ``excess``) against that parameter.
``heatmap``
    For a sweep over two or more parameters: J* over two of them at one theta, and the
    excess over J* of one law (by default the best law but VoI).

``channel``
    For a sweep whose loops share a channel (``CHANNEL_KINDS``; docs/model.md section 9): each
    scheduler's simulated total regulation against the slot count m, with +-1 standard
    error bars and the lower bound for m slots; beside it the budget curve, the least
    total regulation at an average budget of R transmissions a step, with the bounds
    (R = m) marked. Asked of a sweep without a channel, it raises a ``SelectionError``;
    until the channel is computed the figure says so, and, when it failed, why (the
    store's ``failed_channel``).

``frontier``
    Of every sweep, by theta or by rate (docs/model.md section 11): regulation against
    attempt rate, the distortion-transmission frontier. The optimal law's
    (``rate_opt``, ``regulation_opt``) as a line, and each law's Monte Carlo point at
    each cell, with +-1 standard error bars (``cost_se``: in a sweep by theta the
    point's price times its rate is exact, so this is the regulation's error too up to
    the rate's). Axes are logarithmic where the values span more than a decade
    (``LOG_SPAN``). A store laid out before ``rate_opt`` draws the laws only.

A sweep by rate draws the other kinds against its target rates where a sweep by theta
draws them against theta (the x axis says so).

``parameter`` and ``heatmap`` need plant parameters (``storage.dataset.parameter_names``);
asked of a sweep without them, they raise a ``SelectionError``. ``kinds_of(dataset)``
says which kinds a dataset can draw. Other parameters than the drawn ones are held at
one value each (``at``; by default their first).

Only finished cells (``done``) are drawn, so a sweep still running can be plotted; a
figure with nothing to draw says so instead of failing. Figures use the
object-oriented API on the Agg canvas, never pyplot's global state, so a web server
may draw from several threads at once.
"""
from __future__ import annotations

import io
import math
import numbers
from pathlib import Path

import numpy as np
import xarray as xr
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.ticker import FuncFormatter, PercentFormatter
from matplotlib.transforms import ScaledTranslation

from storage.dataset import grid_dims, parameter_names, states, unpadded
from storage.names import CHANNEL_DONE, LOSS, RATE, RATE_POLICY, cell_dim
from storage.paths import replace_file
from workers.monte_carlo import FAMILIES

__all__ = ["KINDS", "SWEEP_KINDS", "PARAMETER_KINDS", "CHANNEL_KINDS", "SelectionError", "figure", "figure_name",
           "kinds_of", "render_png", "save_plot"]

SWEEP_KINDS = ("value", "thresholds", "costs", "tradeoff", "excess", "frontier")
"""The figures of every sweep: the paper's four, the excess and the frontier."""

PARAMETER_KINDS = ("parameter", "heatmap")
"""The figures of a sweep with plant parameters (templates)."""

CHANNEL_KINDS = ("channel",)
"""The figures of a sweep whose loops share a channel."""

KINDS = SWEEP_KINDS + PARAMETER_KINDS + CHANNEL_KINDS

LOG_SPAN = 10.0
"""The frontier's axes are logarithmic where their values span more than this factor."""

MAX_GROUPS = 6
"""Lines of J* against a parameter, one per value of the other parameters."""

ANNOTATED_CELLS = 100
"""A heatmap with at most this many cells prints each cell's value."""

THRESHOLD_POLICIES = FAMILIES
"""The threshold families of the paper's figure 2, in its order."""

MAX_PANELS = 4
"""Systems drawn side by side when none is selected; select one to see any other."""

EXCESS_FOCUS = 3
"""At most this many policies, best first by median excess over J*, set the excess y range."""

EXCESS_REACH = 3.0
"""A third policy sets the excess range only within this many times the second's gap."""

EXCESS_MIN_SPAN = 0.5
"""The narrowest excess y range, in percentage points, so noise is not blown up to fill it."""

DPI = 110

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
_THRESHOLD_AXIS = {
    "quadratic": "η of quadratic (send when e'Me ≥ η)",
    "norm_Ae": "η of norm_Ae (send when ‖Ae‖ ≥ η)",
    "norm_e": "η of norm_e (send when ‖e‖ ≥ η)",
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


def figure(dataset: xr.Dataset, kind: str, *, system=None, theta=None, parameter=None,
           policy=None, at=None) -> Figure:
    """One of the paper's figures of a sweep, on its own Agg canvas.

    Parameters
    ----------
    dataset : xarray.Dataset
        A sweep's dataset (``storage.dataset``), finished or still running.
    kind : {"value", "thresholds", "costs", "tradeoff", "excess", "parameter", "heatmap", "channel"}
    system : str or int, optional
        A system label, or a position along ``system``. For ``value``, the cell's
        system (default: the first). For the other kinds, draw only this system
        (default: every system, at most ``MAX_PANELS`` panels for costs, tradeoff and
        excess). Not used by ``parameter``, ``heatmap`` and ``channel``.
    theta : float, optional
        For ``value``: the finished cell whose theta is nearest to this (default: the
        middle of the sweep's theta values). For ``parameter`` and ``heatmap``: the
        theta nearest to this (default: the middle one). The other kinds draw every theta.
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
        ``channel`` of a sweep without a channel.
    """
    _checked_kind(kind)
    system_index = _system_index(dataset, system)
    theta = _checked_theta(theta)
    if kind in CHANNEL_KINDS:
        result = _channel(_Sweep(dataset))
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
    channel allow."""
    values = {name: np.asarray(dataset[name].values, dtype=float) for name in parameter_names(dataset)}
    channel = CHANNEL_KINDS if CHANNEL_DONE in dataset else ()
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


# --- selection ---------------------------------------------------------------------

def _checked_kind(kind) -> None:
    if not isinstance(kind, str) or kind not in KINDS:
        raise SelectionError("kind", f"must be one of {', '.join(KINDS)}; got {kind!r}")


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


def _notice(sweep: _Sweep, title: str, message: str) -> Figure:
    """A figure that says why there is nothing to draw."""
    result = _new_figure(7, 4)
    axes = result.add_subplot()
    axes.set_axis_off()
    result.suptitle(f"{sweep.name}: {title}", fontsize=12)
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


# --- value: h and E h(Ae + xi) of one cell ---------------------------------------

def _value_cell(sweep: _Sweep, system: int | None, theta: float | None) -> tuple[int, int | None]:
    """The system and theta positions of the cell ``value`` draws: the system's finished
    and solved cell nearest ``theta`` (default: the middle theta); None for a system with
    none."""
    s = 0 if system is None else system
    # a cell done without a solution (as stores were written before a failed value
    # iteration failed its cell) has no grid: NaN from its first point
    first_point = sweep.dataset["grid_e0"].isel(system=s, g0=0).values
    solved = np.flatnonzero(sweep.done[s] & np.isfinite(first_point))
    if solved.size == 0:
        return s, None
    target = float(np.median(sweep.thetas)) if theta is None else theta
    return s, int(solved[np.argmin(np.abs(sweep.thetas[solved] - target))])


def _off_cell(sweep: _Sweep, t: int, theta: float | None) -> bool:
    """Whether the theta asked for is not the drawn cell's own (the title then says so)."""
    return theta is not None and not math.isclose(theta, sweep.thetas[t], rel_tol=1e-6)


def _value(sweep: _Sweep, system: int | None, theta: float | None) -> Figure:
    s, t = _value_cell(sweep, system, theta)
    title = "h and E h(Ae + ξ)"
    if t is None and sweep.done[s].any():
        return _notice(sweep, title, f"value iteration solved no finished cell of system "
                                     f"'{sweep.labels[s]}' (the sweep's errors say why)")
    if t is None:
        return _notice(sweep, title, f"{_NOTHING_DONE} for system '{sweep.labels[s]}'")
    # the system's own grid: a smaller system's functions sit on the leading grid dims
    cell = sweep.dataset.isel(system=s, theta=t)
    n = int(states(sweep.dataset)[s])
    dims = grid_dims(n)
    coordinates, kept = [], []
    for axis in range(n):
        values = np.asarray(cell[f"grid_e{axis}"].values, dtype=float)
        keep = np.flatnonzero(np.isfinite(values))  # NaN padding after the cell's points
        coordinates.append(values[keep])
        kept.append(keep)
    index = np.ix_(*kept)
    h, Eh, voi = (np.asarray(unpadded(cell[name]).transpose(*dims).values, dtype=float)[index]
                  for name in ("h", "Eh", "voi"))
    shown = _slice_axes(np.asarray(sweep.dataset["M"].values[s], dtype=float), coordinates)
    slice_note = ""
    if n >= 3:
        others = [axis for axis in range(n) if axis not in shown]
        middles = {axis: coordinates[axis].size // 2 for axis in others}
        where = tuple(middles.get(axis, slice(None)) for axis in range(n))
        h, Eh, voi = (values[where] for values in (h, Eh, voi))
        levels = [_level(coordinates[axis][middles[axis]]) for axis in others]
        if len(set(levels)) == 1:
            held = " = ".join(f"$e_{axis}$" for axis in others) + f" = {levels[0]:.3g}"
        else:
            held = ", ".join(f"$e_{axis}$ = {level:.3g}" for axis, level in zip(others, levels))
        # 3-D keeps the figure it always had; a 4-D cell names the two axes it shows too
        through = "" if n == 3 else ", ".join(f"$e_{axis}$" for axis in shown) + "; "
        slice_note = f"; slice through {through}{held}"
    J = float(cell["J_opt"].values) if "J_opt" in cell else math.nan
    notes = f"J* = {J:.4g}{slice_note}"
    if _off_cell(sweep, t, theta):
        notes += f"; the finished cell nearest to θ = {theta:.4g}"
    heading = sweep.heading(f"{title}, system '{sweep.labels[s]}', θ = {sweep.thetas[t]:.4g}", notes)
    if n == 1:
        return _value_curves(heading, sweep.thetas[t], coordinates[0], h, Eh, voi)
    return _value_images(heading, shown, [coordinates[axis] for axis in shown], h, Eh, voi)


def _slice_axes(M: np.ndarray, coordinates: list[np.ndarray]) -> tuple[int, ...]:
    """The grid axes the value figure draws: all of them up to n = 2, e_0 and e_1 for
    n = 3 (the figure it always had), and for n >= 4 the two axes that carry the most of
    e'Me over the cell's box, M_ii w_i^2 with w_i the box's half-width along e_i (M the
    system's, in the grid's own coordinates; the identity when not stored), in axis order.
    """
    n = len(coordinates)
    if n <= 3:
        return tuple(range(min(n, 2)))
    weights = np.diag(M[:n, :n]) if np.all(np.isfinite(M[:n, :n])) else np.ones(n)
    share = weights * np.array([np.max(np.abs(values)) ** 2 for values in coordinates])
    return tuple(sorted(np.argsort(-share, kind="stable")[:2].tolist()))


def _level(value: float) -> float:
    """A slice's level as the title prints it: 0 for the middle of a symmetric grid."""
    return 0.0 if abs(value) < 1e-12 else float(value)


def _value_curves(heading, theta, e, h, Eh, voi) -> Figure:
    result = _new_figure(8, 4.8)
    axes = result.add_subplot()
    # a fine resampling, so that the shading meets the interpolated boundary
    fine = np.linspace(e[0], e[-1], 20 * e.size)
    axes.fill_between(fine, 0, 1, where=np.interp(fine, e, voi) >= 0,
                      transform=axes.get_xaxis_transform(), color="C3", alpha=0.12, linewidth=0,
                      label="send region (VoI ≥ 0)")
    axes.plot(e, h, color="C0", linewidth=2, label="h(e)")
    axes.plot(e, Eh, color="C1", linewidth=2, label="E h(Ae + ξ)")
    axes.axhline(theta, color="0.4", linestyle=":", linewidth=1, label="θ (h = θ where sending)")
    for number, crossing in enumerate(_zero_crossings(e, voi)):
        axes.axvline(crossing, color="C3", linewidth=1.2,
                     label=None if number else "send boundary (VoI = 0)")
    axes.set_xlabel("$e_0$, mismatch e = xc − xs (state units)")
    axes.set_ylabel("relative cost (cost units)")
    axes.set_xlim(e[0], e[-1])
    axes.grid(alpha=0.3)
    axes.legend(loc="lower left", fontsize=9, framealpha=0.95)
    result.suptitle(heading, fontsize=11)
    return result


def _zero_crossings(e: np.ndarray, voi: np.ndarray) -> list[float]:
    crossings = []
    for i in np.flatnonzero(np.signbit(voi[:-1]) != np.signbit(voi[1:])):
        a, b = voi[i], voi[i + 1]
        crossings.append(float(e[i] + (e[i + 1] - e[i]) * a / (a - b)) if a != b else float(e[i]))
    return crossings


def _value_images(heading, shown, axes_values, h, Eh, voi) -> Figure:
    e0, e1 = axes_values
    # panels as wide as the box's proportions allow at equal scale, plus the colour bar
    aspect = float(np.clip(np.ptp(e0) / np.ptp(e1), 0.5, 2.0)) if np.ptp(e1) > 0 else 1.0
    result = _new_figure(2 * (3.9 * aspect + 1.7) + 0.4, 5.2)
    panels = _panels(result, 2)
    boundary = np.nanmin(voi) < 0 <= np.nanmax(voi)
    for axes, values, name in zip(panels, (h, Eh), ("h(e)", "E h(Ae + ξ)")):
        # arrays are (first shown axis, second); images want rows along the second
        mesh = axes.pcolormesh(e0, e1, values.T, shading="nearest", cmap="viridis")
        low, high = np.nanmin(values), np.nanmax(values)
        if high > low:
            axes.contour(e0, e1, values.T, levels=np.linspace(low, high, 12)[1:-1],
                         colors="white", linewidths=0.7, alpha=0.8)
        if boundary:
            send = axes.contourf(e0, e1, voi.T, levels=[0, np.inf], colors="none", hatches=["/"])
            # a faint hatch: the values under the send region stay readable
            faint = (("set_hatchcolor", (1.0, 1.0, 1.0, 0.5)), ("set_hatch_linewidth", 0.6))
            for method, value in faint:  # matplotlib >= 3.10; older ones hatch in black
                if hasattr(send, method):
                    getattr(send, method)(value)
            axes.contour(e0, e1, voi.T, levels=[0], colors="C3", linewidths=2)
        result.colorbar(mesh, ax=axes, label=f"{name} (cost units)", shrink=0.85)
        axes.set_title(name + (", relative value (h ≤ θ)" if name == "h(e)" else ""), fontsize=10)
        axes.set_xlabel(f"$e_{shown[0]}$ (state units)")
        axes.set_ylabel(f"$e_{shown[1]}$ (state units)")
        axes.set_aspect("equal")
    if boundary:
        label = "send boundary VoI = 0 (hatched: send, VoI ≥ 0)"
    else:
        everywhere = "all send" if np.nanmin(voi) >= 0 else "no send"
        label = f"send boundary VoI = 0 not on this grid ({everywhere})"
    handles = [Line2D([], [], color="C3" if boundary else "none", linewidth=2, label=label)]
    result.legend(handles=handles, loc="outside lower center", fontsize=9, frameon=False)
    result.suptitle(heading, fontsize=11)
    return result


# --- thresholds: the best eta against theta ------------------------------------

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
    result.suptitle(sweep.heading(title, "each the minimum of its search curve"), fontsize=11)
    return result


# --- costs: J against theta ------------------------------------------------------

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
    result.suptitle(sweep.heading(title, note), fontsize=11)
    return result


# --- tradeoff: regulation against rate ------------------------------------------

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
    result.suptitle(sweep.heading(title, note), fontsize=11)
    return result


# --- frontier: regulation against rate -------------------------------------------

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
    result.suptitle(sweep.heading(title, note or f"laws {at}, ±1 standard error"), fontsize=11)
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


# --- excess: each policy's cost relative to J* -----------------------------------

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
    result.suptitle(sweep.heading(title, note), fontsize=11)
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


# --- parameter and heatmap: results against plant parameters --------------------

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
    result.suptitle(sweep.heading(title, "; ".join(filter(None, [chosen.note(), note]))), fontsize=11)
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
    result.suptitle(sweep.heading(title, "; ".join(notes)), fontsize=11)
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


# --- the channel -------------------------------------------------------------------

_SCHEDULER_STYLE = {
    # (colour, marker, legend) of each channel scheduler (docs/model.md section 9)
    "voi_index": ("C0", "o", "VoI index: the m largest VoI send"),
    "largest_error": ("C1", "s", "largest error: the m largest e'Me send"),
    "round_robin": ("C5", "^", "round robin: m loops in turn"),
}
_TOTAL_REGULATION = "total regulation cost, all loops"


def _channel(sweep: _Sweep) -> Figure:
    """Each scheduler's total regulation against slots with the bound; the budget curve."""
    dataset = sweep.dataset
    if CHANNEL_DONE not in dataset:
        raise SelectionError("kind", "'channel' draws the channel the loops share, and this sweep has "
                                     "none (a \"channel\" section in the sweep file gives one)")
    title = "many loops on one channel"
    if not bool(dataset[CHANNEL_DONE].values):
        failed = dataset.attrs.get("failed_channel") if dataset.attrs.get("status") == "failed" else None
        if failed:  # a retry runs with the status "running": the channel is then only pending
            return _notice(sweep, title, f"the channel failed ({str(failed).splitlines()[0]}); "
                                         "retrying the sweep computes it again")
        return _notice(sweep, title, "the channel is not computed yet: it is, once every "
                                     "system's solution is done")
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
    result.suptitle(sweep.heading(f"{len(sweep.labels)} loops on one channel ({loops})"), fontsize=12)
    return result
