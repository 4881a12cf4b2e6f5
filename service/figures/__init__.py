"""The figures of a sweep's dataset, drawn with matplotlib (docs/service.md, "The figures").

The public face of a package of one figure family a module:

``kinds``
    The registry: ``KINDS`` (``SWEEP_KINDS``, ``PARAMETER_KINDS``, ``CHANNEL_KINDS``),
    ``kinds_of`` (those a dataset can draw), ``figure`` (the one entry that draws a
    kind), ``figure_name`` (the name a figure is kept under), ``render_png`` and
    ``save_plot``.
``common``
    What every figure shares: the dataset's parts they read (a sweep by rate renamed so
    that its target rates take theta's place), the selection of a system and a theta,
    ``SelectionError``, the styles, and the notice of a figure with nothing to draw.
``value``, ``thresholds``, ``costs`` (costs, tradeoff, frontier), ``excess``,
``parametric`` (parameter, heatmap), ``channel``
    One figure family each.

Only finished cells (``done``) are drawn, so a sweep still running can be plotted, and a
figure with nothing to draw says so instead of failing. Figures use the object-oriented
API on the Agg canvas, never pyplot's global state, so a web server may draw from
several threads at once.
"""
from service.figures.common import SelectionError
from service.figures.kinds import (CHANNEL_KINDS, KINDS, PARAMETER_KINDS, SWEEP_KINDS, figure, figure_name, kinds_of,
                                   render_png, save_plot)

__all__ = ["KINDS", "SWEEP_KINDS", "PARAMETER_KINDS", "CHANNEL_KINDS", "SelectionError", "figure", "figure_name",
           "kinds_of", "render_png", "save_plot"]
