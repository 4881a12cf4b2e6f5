"""Text from a sweep (a name, a label, an error) on its way to a terminal.

A name is the user's own text, and the API keeps it as sent: an ANSI or OSC escape
sequence in it would retitle, recolour or rewrite the terminal of whoever lists it.
``printable`` escapes every control character, so the sequence shows as text.
"""
from __future__ import annotations

import re

__all__ = ["printable"]

_CONTROL = re.compile(r"[\x00-\x1f\x7f-\x9f]")  # C0, DEL and C1 (0x9b is a one-byte CSI)


def printable(text: object) -> str:
    """``str(text)`` with each control character as its escape (ESC -> ``\\x1b``)."""
    return _CONTROL.sub(lambda match: f"\\x{ord(match.group()):02x}", str(text))
