"""The one base class of every refusal raised in ``workers``.

The numerics and the sweep file refuse bad inputs with subclasses of ``WorkersError``
(a ``ValueError``), so the service can map all of them to one HTTP status and never
mistake a refusal for a bug.
"""
from __future__ import annotations

__all__ = ["WorkersError", "ArgumentError"]


class WorkersError(ValueError):
    """An input that the numerics or the sweep file refuse."""


class ArgumentError(WorkersError):
    """A function argument out of its domain (the message names the argument)."""
