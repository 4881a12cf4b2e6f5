"""Why a sweep file is refused: each fault named by its place in the document.

``SpecError`` lists every fault of a refused file (``systems[1].W: not symmetric``);
``LimitError`` is a valid sweep over a configured limit, with the estimate it exceeds.
"""
from __future__ import annotations

from typing import Any, NamedTuple

from workers.errors import WorkersError

__all__ = ["Fault", "SpecError", "LimitError"]


class Fault(NamedTuple):
    """One reason a sweep file is refused.

    Attributes
    ----------
    location : str
        Where in the document, e.g. ``systems[1].W`` or ``theta[3]``; empty for the
        document as a whole.
    reason : str
        Why, e.g. ``not symmetric``.
    """

    location: str
    reason: str

    def __str__(self) -> str:
        return f"{self.location}: {self.reason}" if self.location else self.reason


class SpecError(WorkersError):
    """A sweep file is refused; ``faults`` lists every reason, in document order."""

    def __init__(self, faults: list[Fault]):
        self.faults = list(faults)
        super().__init__("\n".join(str(fault) for fault in self.faults))


class LimitError(SpecError):
    """A valid sweep exceeds a configured limit; ``estimate`` holds the figures."""

    def __init__(self, faults: list[Fault], estimate: dict[str, Any]):
        super().__init__(faults)
        self.estimate = estimate


class _Faults(ValueError):
    """Carries faults with locations relative to the validator's place through pydantic.

    pydantic keeps the raised exception in the error's ``ctx``, so ``_faults_from``
    can recover the structured faults instead of parsing messages.
    """

    def __init__(self, faults: list[Fault]):
        super().__init__("; ".join(str(fault) for fault in faults))
        self.faults = faults


class _LimitFaults(_Faults):
    """Faults of a limit found while validating; ``load_spec`` raises a ``LimitError``."""

    def __init__(self, faults: list[Fault], estimate: dict[str, Any]):
        super().__init__(faults)
        self.estimate = estimate


def _join(prefix: str, location: str) -> str:
    if not prefix or not location:
        return prefix or location
    return prefix + location if location.startswith("[") else f"{prefix}.{location}"
