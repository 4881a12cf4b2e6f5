"""Sweep files that are refused before validation, each with the place and the words of
its refusal: the bounds of ``service.sweepfile.read_document``.

Each is a valid sweep file (a scalar plant, two thetas, tiny Monte Carlo) but for one
thing, so that the refusal comes from that thing. Three of them were 500s once, and the
connection they came on was reset: a body nested 5,000 deep (RecursionError), a seed
of 5,000 digits (Python's int-str limit) and a latin-1 byte in the name
(UnicodeDecodeError).
"""
from __future__ import annotations

import json
from typing import NamedTuple

from service.sweepfile import MAX_NESTING, MAX_NUMBER_LENGTH

SWEEP = {
    "name": "tiny",
    "systems": [{"label": "s", "A": 1.2, "B": 1, "C": 1, "W": 1, "V": 1, "Q": 1, "R": 1}],
    "theta": [0.5, 2.0],
    "monte_carlo": {"trials": 50, "horizon": 100, "parameters": 10, "seed": 3},
    "closed_loop": None,
}
SLOT = "\x00slot\x00"


def with_raw(path: tuple, raw: bytes, document: dict = SWEEP) -> bytes:
    """``document`` as JSON bytes, with the value at ``path`` written as ``raw``."""
    copy = json.loads(json.dumps(document))
    place = copy
    for key in path[:-1]:
        place = place[key]
    place[path[-1]] = SLOT
    return json.dumps(copy).encode().replace(json.dumps(SLOT).encode(), raw)


class BadBody(NamedTuple):
    name: str
    body: bytes
    field: str
    """Where the refusal places the fault (``body``: the file as a whole)."""
    words: str
    """Words of the refusal's reason."""


SWEEP_TEMPLATE_WITH_ESCAPE = json.dumps({**SWEEP, "systems": [
    {"label": "pole\x1b[31m", "parameters": {"a": [1.1, 1.2]}, "A": "a", "B": 1, "C": 1, "W": 1, "V": 1, "Q": 1,
     "R": 1}]}).encode()
"""A template whose label holds a terminal's escape sequence."""


def _nested(depth: int) -> bytes:
    return b"[" * depth + b"]" * depth


BAD_BODIES = (
    BadBody("nested_5000_deep", with_raw(("name",), _nested(5000)), "body", "nest 5001 deep"),
    BadBody("nested_one_past_the_bound", with_raw(("name",), _nested(MAX_NESTING)), "body",
            f"nest {MAX_NESTING + 1} deep, over the limit of {MAX_NESTING}"),
    BadBody("seed_of_5000_digits", with_raw(("monte_carlo", "seed"), b"9" * 5000),
            "monte_carlo.seed", "a number of 5000 characters, over the limit"),
    BadBody("seed_one_digit_past_the_bound",
            with_raw(("monte_carlo", "seed"), b"1" * (MAX_NUMBER_LENGTH + 1)),
            "monte_carlo.seed", f"{MAX_NUMBER_LENGTH + 1} characters"),
    BadBody("theta_of_5000_digits", with_raw(("theta", 0), b"0." + b"5" * 4998),
            "theta[0]", "a number of 5000 characters"),
    BadBody("latin1_byte_in_the_name", with_raw(("name",), '"café"'.encode("latin-1")),
            "name", "not UTF-8: byte 0xe9"),
    BadBody("latin1_byte_in_a_key", with_raw(("closed_loop",), b"null").replace(
        b'"closed_loop"', '"clos\xe9d_loop"'.encode("latin-1")), "clos\\xe9d_loop",
        "key not UTF-8: byte 0xe9"),
    BadBody("latin1_byte_outside_a_string", with_raw(("name",), b"\xe9"), "body",
            "not UTF-8: byte 0xe9 at line 1, column 10"),
    BadBody("lone_surrogate_in_the_name", with_raw(("name",), b'"\\ud800"'), "name",
            "\\ud800 is half of a UTF-16 surrogate pair"),
    BadBody("NaN_theta", with_raw(("theta", 0), b"NaN"), "theta[0]", "NaN is not JSON"),
    BadBody("Infinity_W", with_raw(("systems", 0, "W"), b"-Infinity"), "systems[0].W",
            "-Infinity is not JSON"),
    BadBody("1e400_horizon", with_raw(("monte_carlo", "horizon"), b"1e400"),
            "monte_carlo.horizon", "1e400 is beyond the range of a float"),
    BadBody("a_key_given_twice", with_raw(("name",), b'"a", "name": "b"'), "name",
            "given 2 times in one object"),
    BadBody("an_array", _nested(1), "body", "a sweep file is a JSON object, not an array"),
    BadBody("a_number", b"3", "body", "a sweep file is a JSON object, not a number"),
)

BAD_FIELDS = (
    BadBody("NUL_in_a_label", with_raw(("systems", 0, "label"), b'"s\\u0000t"'), "systems[0].label",
            "must not hold control or bidirectional characters: U+0000 at position 1"),
    BadBody("right_to_left_override_in_a_label", with_raw(("systems", 0, "label"), b'"s\\u202et"'),
            "systems[0].label", "control or bidirectional characters: U+202E"),
    BadBody("C1_control_in_the_name", with_raw(("name",), b'"tiny\\u0085"'), "name",
            "control or bidirectional characters: U+0085 at position 4"),
    BadBody("escape_in_a_template_label", SWEEP_TEMPLATE_WITH_ESCAPE, "systems[0].label",
            "control or bidirectional characters: U+001B"),
    BadBody("trials_as_a_string", with_raw(("monte_carlo", "trials"), b'"50"'), "monte_carlo.trials",
            "Input should be a valid integer"),
    BadBody("trials_as_true", with_raw(("monte_carlo", "trials"), b"true"), "monte_carlo.trials",
            "Input should be a valid integer"),
    BadBody("no_noise_at_all", json.dumps({**SWEEP, "systems": [
        {"label": "quiet", "A": [[1.3, 0], [0, -1.1]], "B": [[0.1], [0.1]], "C": [[1, 0], [0, 1]],
         "W": [[0, 0], [0, 0]], "V": [[0, 0], [0, 0]], "Q": [[1, 0], [0, 1]], "R": [[1]]}]}).encode(),
        "systems[0].V", "W and V are both zero"),
    BadBody("theta_past_the_largest_solved", with_raw(("theta",), b"[0.5, 1e300]"), "theta",
            "system 's': theta 1e+300 is 2.89e+299 times this plant's scale tr(M Xi) = 3.45582; the solver "
            "takes prices up to 1e+05 times it"),
    BadBody("a_loss_a_hair_below_1", with_raw(("systems", 0, "loss"), b"0.999999"), "systems[0].loss",
            "0.999999 reaches the critical drop probability 1/rho(A)^2 = 0.694"),
)
"""Valid JSON refused by the sweep file's validation (``service.sweepfile.load_spec``) at
one field: a label or name holding a control or bidirectional character, a count given
as a string or a boolean (as a theta given as a string is), a loss over the critical
one, said in its own digits, a theta whose answer is a limit the solver cannot resolve."""
