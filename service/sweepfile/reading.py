"""A sweep file's JSON, read within bounds (docs/sweep-file.md): ``read_document``.

UTF-8 only, nesting and number lengths bounded before they cost time or stack, NaN,
Infinity, repeated keys and lone surrogates refused, each at its place in the document.
"""
from __future__ import annotations

import json
import math
import os
import re
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from service.sweepfile.faults import Fault, LimitError, SpecError, _join

__all__ = ["read_document", "MAX_NESTING", "MAX_NUMBER_LENGTH"]


MAX_NESTING = 32
"""Arrays and objects a sweep file may nest in one another. A valid file nests at most
five deep (``systems[0].A[0][0]``); the bound keeps a deeper one from exhausting the
parser's stack (Python's recursion limit, near 1000)."""

MAX_NUMBER_LENGTH = 100
"""Characters of one number as written. A float has 17 significant digits; the bound
keeps an integer of thousands of digits from costing quadratic time to read (Python
refuses those past 4300 digits)."""

_STRING = re.compile(r'"[^"\\]*(?:\\.[^"\\]*)*"?', re.DOTALL)
"""A JSON string as the parser reads one (an unclosed one runs to the end)."""

_SURROGATE = re.compile("[\ud800-\udfff]")
_SURROGATE_IN_TEXT = re.compile(r"[\ud800-\udfff]|\\u[dD][89a-fA-F]")
"""A surrogate in JSON text: a byte kept, a str's own, or a \\u escape of one."""


class _Refused(NamedTuple):
    """Stands in the parsed document for a value that is refused, until it is located."""

    reason: str


def read_document(source: Any, *, limits=None) -> Any:
    """The JSON document of a sweep file, read within bounds; not yet validated.

    The bytes must be UTF-8; arrays and objects nest at most ``MAX_NESTING`` deep
    (checked before parsing); a number has at most ``MAX_NUMBER_LENGTH`` characters
    and fits a float; NaN and Infinity (not JSON) and a key given twice in one object
    are refused; a string holds Unicode characters only (no lone surrogate).

    Parameters
    ----------
    source : str, os.PathLike or bytes
        A path to a JSON file, JSON text (a str starting with ``{``) or bytes of JSON.
    limits : service.config.Limits, optional
        When given, the file's size is checked against ``max_body_bytes``.

    Raises
    ------
    SpecError
        Listing every fault with its place (``name: not UTF-8: byte 0xe9 ...``).
    LimitError
        If the file is larger than ``limits.max_body_bytes``.
    """
    raw = _read(source)
    size = len(raw) if isinstance(raw, bytes) else len(raw.encode("utf-8", "surrogatepass"))
    if limits is not None and size > limits.max_body_bytes:
        raise LimitError(
            [Fault("", f"the sweep file has {size} bytes, over the limit of "
                       f"{limits.max_body_bytes} (VOI_SWEEP_MAX_BODY_BYTES)")],
            {"body_bytes": size},
        )
    text, faults = (raw, []) if isinstance(raw, str) else _decoded(raw)
    depth = _depth(text)
    if depth > MAX_NESTING:
        raise SpecError([*faults, Fault("", f"arrays and objects nest {depth} deep, over the "
                                            f"limit of {MAX_NESTING}")])
    hooks = _Hooks()
    try:
        document = hooks.loads(text)
    except json.JSONDecodeError as error:
        raise SpecError([*faults, Fault("", f"not valid JSON: {error}")]) from None
    located = []
    if hooks.refused or _SURROGATE_IN_TEXT.search(text):  # a walk of a large document costs seconds
        located = _located_refusals(document, "", kept_bytes=bool(faults))
    if not isinstance(document, dict):
        kind = {list: "an array", str: "a string", bool: "true or false", type(None): "null"}
        located.append(Fault("", "a sweep file is a JSON object, not "
                                 + kind.get(type(document), "a number")))
    if faults and located:
        faults = []  # the strings that hold the bytes are named instead
    if faults or located:
        raise SpecError([*faults, *located])
    return document


def _decoded(data: bytes) -> tuple[str, list[Fault]]:
    """``data`` as UTF-8 text; bytes that are not UTF-8 kept as lone surrogates, with a
    fault that says where the first one is."""
    try:
        return data.decode("utf-8"), []
    except UnicodeDecodeError as error:
        # parsed anyway, so that the strings holding the bytes are named
        line = data.count(b"\n", 0, error.start) + 1
        column = error.start - (data.rfind(b"\n", 0, error.start) + 1) + 1
        return data.decode("utf-8", errors="surrogateescape"), [Fault(
            "", f"not UTF-8: byte 0x{data[error.start]:02x} at line {line}, column {column}; "
                "a sweep file is UTF-8 text")]


def _depth(text: str) -> int:
    """How deep arrays and objects nest in the JSON ``text`` (exact when it is valid).

    Strings are taken out first, then the brackets are counted at C speed: a bracket
    within a string does not nest.
    """
    brackets = np.frombuffer(_STRING.sub("", text).encode("utf-8", "surrogatepass"), np.uint8)
    steps = ((brackets == ord("[")).astype(np.int64) + (brackets == ord("{"))
             - (brackets == ord("]")) - (brackets == ord("}")))
    return int(np.cumsum(steps).max(initial=0))


class _Hooks:
    """``json.loads``'s hooks: each value it refuses stands as a ``_Refused`` in the
    document, to be located; ``refused`` says whether there is one to look for."""

    def __init__(self):
        self.refused = False

    def loads(self, text: str) -> Any:
        return json.loads(text, parse_int=self.integer, parse_float=self.float,
                          parse_constant=self.constant, object_pairs_hook=self.object)

    def refuse(self, reason: str) -> _Refused:
        self.refused = True
        return _Refused(reason)

    def integer(self, literal: str) -> int | _Refused:
        if len(literal) > MAX_NUMBER_LENGTH:
            return self.refuse(f"a number of {len(literal)} characters, over the limit of "
                               f"{MAX_NUMBER_LENGTH}")
        return int(literal)

    def float(self, literal: str) -> float | _Refused:
        if len(literal) > MAX_NUMBER_LENGTH:
            return self.integer(literal)
        value = float(literal)
        if not math.isfinite(value):
            return self.refuse(f"{literal} is beyond the range of a float (about 1.8e308)")
        return value

    def constant(self, literal: str) -> _Refused:
        return self.refuse(f"{literal} is not JSON; write a number")

    def object(self, pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        document = dict(pairs)
        if len(document) < len(pairs):
            keys = [key for key, _ in pairs]
            for key in document:
                if keys.count(key) > 1:
                    document[key] = self.refuse(f"given {keys.count(key)} times in one object")
        return document


def _located_refusals(value: Any, location: str, kept_bytes: bool) -> list[Fault]:
    """Each refused value, and each string that is not Unicode text, with its place.

    ``kept_bytes``: the text holds bytes that are not UTF-8, as U+DC80..U+DCFF.
    """
    if isinstance(value, _Refused):
        return [Fault(location, value.reason)]
    if isinstance(value, str):
        return [Fault(location, _not_text(value, kept_bytes))] if _SURROGATE.search(value) else []
    if isinstance(value, list):
        return [fault for index, item in enumerate(value)
                for fault in _located_refusals(item, _join(location, f"[{index}]"), kept_bytes)]
    if isinstance(value, dict):
        faults = []
        for key, item in value.items():
            place = _join(location, _SURROGATE.sub(lambda found: _escaped(found.group(), kept_bytes), key))
            if _SURROGATE.search(key):
                faults.append(Fault(place, f"key {_not_text(key, kept_bytes)}"))
            faults.extend(_located_refusals(item, place, kept_bytes))
        return faults
    return []


def _kept_byte(character: str, kept_bytes: bool) -> int | None:
    """The byte that surrogateescape kept as ``character``, if it is one."""
    code = ord(character)
    return code - 0xDC00 if kept_bytes and 0xDC80 <= code <= 0xDCFF else None


def _escaped(character: str, kept_bytes: bool) -> str:
    byte = _kept_byte(character, kept_bytes)
    return f"\\u{ord(character):04x}" if byte is None else f"\\x{byte:02x}"


def _not_text(text: str, kept_bytes: bool) -> str:
    character = _SURROGATE.search(text).group()
    byte = _kept_byte(character, kept_bytes)
    if byte is None:
        return f"not Unicode text: \\u{ord(character):04x} is half of a UTF-16 surrogate pair"
    return f"not UTF-8: byte 0x{byte:02x}; a sweep file is UTF-8 text"


def _read(source: Any) -> bytes | str:
    if isinstance(source, bytes) or isinstance(source, str) and source.lstrip().startswith("{"):
        return source
    if isinstance(source, (str, os.PathLike)):
        path = Path(source)
        try:
            return path.read_bytes()
        except OSError as error:
            raise SpecError([Fault("", f"cannot read {str(path)!r}: {error.strerror}")]) from None
    raise SpecError([Fault("", f"expected a path, JSON text or a mapping, "
                               f"got {type(source).__name__}")])
