"""The expression language of system templates (docs/sweep-file.md).

A template's matrix entries, or whole matrices, may be small expressions over the
template's parameters::

    "a"        "w * I"        "-(a - 1) ** 2"        "0.5 * q + 1e-3"

The grammar, and nothing more (Python's precedence; ``**`` binds tighter than unary
minus on its left and is right-associative)::

    sum     := product (("+" | "-") product)*
    product := unary (("*" | "/") unary)*
    unary   := "-" unary | power
    power   := atom ("**" unary)?
    atom    := number | name | "I" | "(" sum ")"

Names are the template's parameters; ``I`` is the identity of the size the matrix
slot needs. An expression is parsed once into a small tree and evaluated by walking
it: nothing is ever handed to ``eval``. Attribute access, calls, indexing, dunder
names, strings and every other construct are refused with a reason.

Values are scalars or multiples of the identity (the only matrix the grammar can
name), so a matrix value is held as its coefficient. Adding a scalar to a matrix is
refused (write ``a * I``), as are division by a matrix and a matrix exponent.
"""
from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Union

__all__ = ["ExpressionError", "Expression", "Identity", "parse", "IDENTITY"]

IDENTITY = "I"
"""The name of the identity matrix in expressions."""

MAX_LENGTH = 500
"""Characters per expression: a template is a few short formulas, not a program."""

MAX_DEPTH = 50
"""Nesting of parentheses and operators, so that a parse never exhausts the stack."""


class ExpressionError(ValueError):
    """An expression is not in the grammar, or cannot be evaluated at some values."""


@dataclass(frozen=True)
class Identity:
    """``coefficient * I``, the identity of the fitting size times a scalar."""

    coefficient: float


Value = Union[float, Identity]

_TOKEN = re.compile(r"""
    (?P<space>\s+)
  | (?P<number>(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)
  | (?P<name>[A-Za-z_][A-Za-z0-9_]*)
  | (?P<op>\*\*|[-+*/()])
""", re.VERBOSE)

# Why a character outside the grammar is refused, for the constructs people try.
_REFUSED = {
    ".": "attribute access is not allowed",
    "[": "indexing is not allowed",
    "]": "indexing is not allowed",
    ",": "commas are not allowed (one expression per entry)",
    "'": "strings are not allowed",
    '"': "strings are not allowed",
    "@": "@ is not allowed (I is the only matrix; write a * I)",
    "%": "% is not allowed",
    "=": "assignment and comparison are not allowed",
    "<": "comparison is not allowed",
    ">": "comparison is not allowed",
    "!": "comparison is not allowed",
    "^": "^ is not allowed (write ** for powers)",
    "~": "~ is not allowed",
    "&": "& is not allowed",
    "|": "| is not allowed",
    ":": ": is not allowed",
    ";": "; is not allowed",
    "{": "braces are not allowed",
    "}": "braces are not allowed",
}


def _tokens(text: str) -> list[tuple[str, str, int]]:
    tokens, position = [], 0
    while position < len(text):
        match = _TOKEN.match(text, position)
        if match is None:
            character = text[position]
            reason = _REFUSED.get(character, f"{character!r} is not in the grammar")
            raise ExpressionError(f"{reason} ({character!r} at position {position})")
        kind = match.lastgroup
        if kind == "name" and (match.group().startswith("__") or match.group().endswith("__")):
            # refused first, whatever follows: the way out of every sandbox starts here
            raise ExpressionError(f"dunder names are not allowed ({match.group()!r})")
        if kind != "space":
            tokens.append((kind, match.group(), position))
        position = match.end()
    return tokens


class _Parser:
    """Recursive descent over the tokens; builds tuples ("num", x), ("name", s),
    ("I",), ("neg", node), (op, left, right)."""

    def __init__(self, text: str):
        self.tokens = _tokens(text)
        self.position = 0
        self.depth = 0

    def peek(self) -> tuple[str, str, int] | None:
        return self.tokens[self.position] if self.position < len(self.tokens) else None

    def take(self) -> tuple[str, str, int]:
        token = self.tokens[self.position]
        self.position += 1
        return token

    def parse(self):
        if not self.tokens:
            raise ExpressionError("empty expression")
        tree = self.sum()
        token = self.peek()
        if token is not None:
            raise ExpressionError(f"unexpected {token[1]!r} at position {token[2]}")
        return tree

    def nested(self):
        self.depth += 1
        if self.depth > MAX_DEPTH:
            raise ExpressionError(f"nested more than {MAX_DEPTH} deep")

    def sum(self):
        self.nested()
        tree = self.product()
        while (token := self.peek()) is not None and token[1] in ("+", "-"):
            self.take()
            tree = (token[1], tree, self.product())
        self.depth -= 1
        return tree

    def product(self):
        tree = self.unary()
        while (token := self.peek()) is not None and token[1] in ("*", "/"):
            self.take()
            tree = (token[1], tree, self.unary())
        return tree

    def unary(self):
        token = self.peek()
        if token is not None and token[1] == "-":
            self.take()
            self.nested()
            tree = ("neg", self.unary())
            self.depth -= 1
            return tree
        return self.power()

    def power(self):
        base = self.atom()
        token = self.peek()
        if token is not None and token[1] == "**":
            self.take()
            self.nested()
            exponent = self.unary()
            self.depth -= 1
            return ("**", base, exponent)
        return base

    def atom(self):
        token = self.peek()
        if token is None:
            raise ExpressionError("the expression ends where a number, a name or '(' was expected")
        kind, text, position = self.take()
        if kind == "number":
            return ("num", float(text))
        if kind == "name":
            following = self.peek()
            if following is not None and following[1] == "(":
                raise ExpressionError(f"calls are not allowed ({text}(...) at position {position})")
            return ("I",) if text == IDENTITY else ("name", text)
        if text == "(":
            tree = self.sum()
            closing = self.peek()
            if closing is None or closing[1] != ")":
                raise ExpressionError(f"'(' at position {position} is never closed")
            self.take()
            following = self.peek()
            if following is not None and following[1] == "(":
                raise ExpressionError(f"calls are not allowed ('(' at position {following[2]})")
            return tree
        raise ExpressionError(f"unexpected {text!r} at position {position}")


def _kind(tree) -> str:
    """The static type of a tree: "scalar" or "matrix"; refuses ill-typed operations."""
    head = tree[0]
    if head in ("num", "name"):
        return "scalar"
    if head == "I":
        return "matrix"
    if head == "neg":
        return _kind(tree[1])
    left, right = _kind(tree[1]), _kind(tree[2])
    if head in "+-":
        if left != right:
            raise ExpressionError(f"{head} between a number and a matrix: "
                                  "write the number times I (e.g. 1 + a * I)")
        return left
    if head == "*":
        return "matrix" if "matrix" in (left, right) else "scalar"
    if head == "/":
        if right == "matrix":
            raise ExpressionError("division by a matrix is not allowed")
        return left
    # "**"
    if right == "matrix":
        raise ExpressionError("a matrix exponent is not allowed")
    return left


def _names(tree) -> set[str]:
    if tree[0] == "name":
        return {tree[1]}
    return set().union(*(_names(child) for child in tree[1:] if isinstance(child, tuple)))


@dataclass(frozen=True)
class Expression:
    """A parsed expression.

    Attributes
    ----------
    text : str
        As written.
    names : frozenset of str
        The parameter names it uses (``I`` excluded).
    is_matrix : bool
        Whether it is a multiple of the identity (uses I) rather than a number.
    """

    text: str
    tree: tuple
    names: frozenset
    is_matrix: bool

    def evaluate(self, values: Mapping[str, float]) -> Value:
        """The value at ``values`` (one float per name): a float, or an ``Identity``.

        Raises
        ------
        ExpressionError
            For a name without a value, a division by zero, an overflow, a complex or
            non-finite result.
        """
        try:
            result = _evaluate(self.tree, values)
        except ZeroDivisionError:
            raise ExpressionError("division by zero") from None
        except OverflowError:
            raise ExpressionError("the value overflows") from None
        number = result.coefficient if isinstance(result, Identity) else result
        if isinstance(number, complex):
            raise ExpressionError("the value is complex (a negative number to a fractional power)")
        if not math.isfinite(number):
            raise ExpressionError(f"the value is not finite ({number})")
        return result


def _evaluate(tree, values: Mapping[str, float]) -> Value:
    head = tree[0]
    if head == "num":
        return tree[1]
    if head == "name":
        if tree[1] not in values:
            raise ExpressionError(f"unknown name {tree[1]!r}")
        return float(values[tree[1]])
    if head == "I":
        return Identity(1.0)
    if head == "neg":
        value = _evaluate(tree[1], values)
        return Identity(-value.coefficient) if isinstance(value, Identity) else -value
    left, right = _evaluate(tree[1], values), _evaluate(tree[2], values)
    matrix = isinstance(left, Identity) or isinstance(right, Identity)
    a = left.coefficient if isinstance(left, Identity) else left
    b = right.coefficient if isinstance(right, Identity) else right
    if head == "+":
        result = a + b
    elif head == "-":
        result = a - b
    elif head == "*":
        result = a * b  # (a I)(b I) = ab I, and a (b I) = ab I
    elif head == "/":
        result = a / b
    else:
        if isinstance(left, Identity) and not float(b).is_integer():
            raise ExpressionError(f"a matrix to a non-integer power ({b!r})")
        if isinstance(left, Identity) and a == 0 and b < 0:
            raise ZeroDivisionError
        result = a ** b
        if isinstance(result, complex):
            raise ExpressionError("the value is complex (a negative number to a fractional power)")
    return Identity(result) if matrix else result


def parse(text: str) -> Expression:
    """Parse one expression of the grammar in the module docstring.

    Raises
    ------
    ExpressionError
        Naming what is not in the grammar and where.
    """
    if not isinstance(text, str):
        raise ExpressionError(f"an expression must be a string, got {type(text).__name__}")
    if len(text) > MAX_LENGTH:
        raise ExpressionError(f"longer than {MAX_LENGTH} characters")
    tree = _Parser(text).parse()
    return Expression(text=text, tree=tree, names=frozenset(_names(tree)), is_matrix=_kind(tree) == "matrix")
