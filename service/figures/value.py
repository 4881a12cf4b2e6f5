"""The value figure: h and E h(Ae + xi) over one cell's grid, with the send boundary
VoI = 0 (docs/model.md section 7); a slice through two axes above n = 2."""
from __future__ import annotations

import math

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from service.figures.common import _NOTHING_DONE, _Sweep, _new_figure, _notice, _panels, _suptitle
from storage.dataset import grid_dims, states, unpadded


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
    _suptitle(result, heading, fontsize=11)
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
    _suptitle(result, heading, fontsize=11)
    return result
