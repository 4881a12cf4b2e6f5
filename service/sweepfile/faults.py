"""Why a sweep file is refused: each fault named by its place in the document.

``SpecError`` lists every fault of a refused file (``systems[1].W: not symmetric``);
``LimitError`` is a valid sweep over a configured limit, with the estimate it exceeds.
"""
from __future__ import annotations

from typing import Any, NamedTuple

from pydantic import ValidationError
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


# Tags of the unions; pydantic puts them into error locations, users never wrote them.
_THETA_TAGS = ("range", "list")
_SYSTEM_TAGS = ("system", "template")


def _is_tag(loc: tuple[str | int, ...], index: int) -> bool:
    item = loc[index]
    if index > 0 and item in _THETA_TAGS and isinstance(loc[index - 1], str):
        # theta's own tag, or a parameter's (systems[i].parameters.<name>.<tag>)
        if loc[index - 1] in ("theta", "rate") or (index > 1 and loc[index - 2] == "parameters"):
            return True
    return (item in _SYSTEM_TAGS and index > 1 and isinstance(loc[index - 1], int)
            and loc[index - 2] == "systems")


def _location(loc: tuple[str | int, ...]) -> str:
    parts: list[str] = []
    for index, item in enumerate(loc):
        if _is_tag(loc, index):
            continue
        if isinstance(item, int):
            parts.append(f"[{item}]")
        else:
            parts.append(f".{item}" if parts else str(item))
    return "".join(parts)


def _faults_from(error: ValidationError) -> list[Fault]:
    faults = []
    for item in error.errors():
        loc = tuple(item["loc"])
        raised = item.get("ctx", {}).get("error")
        if isinstance(raised, _Faults):
            faults.extend(
                Fault(_join(_location(loc), sub.location), sub.reason) for sub in raised.faults
            )
        elif isinstance(raised, ValueError):
            # our own validators' messages, without pydantic's "Value error, " prefix
            faults.append(Fault(_location(loc), str(raised)))
        else:
            faults.append(Fault(_location(loc), item["msg"]))
    return faults
