"""The policy grammar: the named laws of docs/model.md section 5 and how a spec is read.

A policy is given as one of

* ``"greedy"``: send when e'We >= theta, W = ``model.weight(delay)``;
* ``("quadratic", eta)``: send when e'We >= eta;
* ``("norm_Ae", eta)``: send when ||Ae|| >= eta;
* ``("norm_e", eta)``: send when ||e|| >= eta;
* ``("periodic", N)``: send at the steps k with k % N == 0 (N >= 1);
* a value-iteration ``Solution`` (or ``("voi", solution)``): send when
  ``solution.policy(e)`` is True (VoI(e) >= 0; outside its grid it sends);
* ``("voi_lossless", solution)``: on a lossy link, the VoI law of the lossless link at
  theta / (1 - loss), ``solution = solve(problem.lossless())``, run with the drops. Its
  excess over J* is what ignoring the loss costs (docs/model.md section 8);
* any callable ``f(e)`` taking e of shape (B, n) and returning a bool array of shape
  (B,): send where True.

The word lists here are the project's only ones: the sweep file (``service.sweepfile``), the
tasks and the plots import them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from workers.errors import ArgumentError
from workers.monte_carlo import _kernels

__all__ = ["POLICIES", "LAWS", "FAMILIES", "SEARCHED"]

FAMILIES = ("quadratic", "norm_Ae", "norm_e")
"""The threshold families: send when score(e) >= eta."""

SEARCHED = FAMILIES + ("periodic",)
"""The laws whose parameter comes from a search curve."""

POLICIES = ("voi", "quadratic", "greedy", "norm_Ae", "norm_e", "periodic")
"""The named laws of docs/model.md section 5: those a sweep runs when its file names none."""

LAWS = POLICIES + ("voi_lossless",)
"""Every named law, each of which a sweep file may ask for: ``POLICIES`` and
``voi_lossless`` (docs/model.md section 8). voi_lossless is not a default: on a lossless link
it is the voi law itself; ask for it to measure what ignoring a loss costs."""


@dataclass(frozen=True)
class Law:
    """A resolved policy: exactly one of ``family``, ``period`` or ``sends`` is set."""

    name: str
    parameter: float | None = None
    family: str | None = None
    period: int | None = None
    sends: Callable | None = None


def is_solution(policy) -> bool:
    """Whether ``policy`` is a value-iteration ``Solution`` (by its interface)."""
    return callable(getattr(policy, "policy", None)) and hasattr(policy, "J") and hasattr(
        policy, "theta"
    )


def _positive(name: str, value) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ArgumentError(f"policy: the parameter of {name!r} must be a number, got {value!r}") from None
    if not (math.isfinite(value) and value >= 0):
        raise ArgumentError(f"policy: the parameter of {name!r} must be finite and >= 0, got {value!r}")
    return value


def resolve(policy, theta: float, loss: float = 0.0) -> Law:
    """Turn a policy spec (see the module docstring) into a ``Law`` at ``theta`` on a link
    of ``loss``."""
    if is_solution(policy):
        return Law("voi", sends=policy.policy)
    if isinstance(policy, str):
        if policy == "greedy":
            return Law("greedy", family="quadratic", parameter=theta)
        if policy == "voi":
            raise ArgumentError("policy: 'voi' needs its Solution; pass the Solution itself or ('voi', solution)")
        if policy == "voi_lossless":
            raise ArgumentError("policy: 'voi_lossless' needs its lossless Solution; pass "
                                "('voi_lossless', solve(problem.lossless()))")
        if policy in SEARCHED:
            raise ArgumentError(f"policy: {policy!r} needs a parameter; pass ({policy!r}, value)")
        raise ArgumentError(f"policy: unknown name {policy!r}; expected one of {LAWS}")
    if isinstance(policy, tuple):
        if len(policy) != 2 or not isinstance(policy[0], str):
            raise ArgumentError(f"policy: a tuple must be (name, parameter), got {policy!r}")
        name, parameter = policy
        if name in FAMILIES:
            return Law(name, parameter=_positive(name, parameter), family=name)
        if name == "periodic":
            try:
                whole = not isinstance(parameter, (bool, np.bool_)) and int(parameter) == parameter >= 1
            except (TypeError, ValueError, OverflowError):
                whole = False
            if not whole:
                raise ArgumentError(f"policy: the period of 'periodic' must be an integer >= 1, got {parameter!r}")
            return Law("periodic", parameter=float(int(parameter)), period=int(parameter))
        if name == "greedy":
            if parameter is not None:
                raise ArgumentError("policy: 'greedy' takes no parameter (its threshold is theta)")
            return Law("greedy", family="quadratic", parameter=theta)
        if name == "voi":
            if not is_solution(parameter):
                raise ArgumentError("policy: ('voi', x) needs a value-iteration Solution as x")
            return Law("voi", sends=parameter.policy)
        if name == "voi_lossless":
            return Law("voi_lossless", sends=_lossless_solution(parameter, theta, loss).policy)
        raise ArgumentError(f"policy: unknown name {name!r}; expected one of {LAWS}")
    if callable(policy):
        return Law(getattr(policy, "__name__", "callable"), sends=policy)
    raise ArgumentError(
        "policy: expected a name, a (name, parameter) tuple, a Solution or a callable, "
        f"got {type(policy).__name__}"
    )


def _lossless_solution(solution, theta: float, loss: float):
    """``solution`` if it was solved for a lossless link at theta / (1 - loss)."""
    if not is_solution(solution):
        raise ArgumentError("policy: ('voi_lossless', x) needs a value-iteration Solution as x")
    solved_loss = getattr(solution, "loss", 0.0)
    if solved_loss != 0 or not math.isclose(solution.theta, theta / (1 - loss), rel_tol=1e-12):
        raise ArgumentError(
            f"policy: 'voi_lossless' needs a Solution of the lossless link at theta / (1 - loss) = "
            f"{theta / (1 - loss):.6g}, got one at theta={solution.theta:.6g}, loss={solved_loss:.6g}"
        )
    return solution


def decide(law: Law, k: int, e: np.ndarray, quadratic_form: np.ndarray, moved: np.ndarray) -> np.ndarray:
    """delta at step k for the states e (columns, shape (n, B)) -> bool, shape (B,).

    ``quadratic_form`` (e'We) and ``moved`` (Ae) are the loop's own, as in
    ``_kernels.score``. A callable law sees the rows e.T, read-only.
    """
    if law.period is not None:
        return np.full(e.shape[1], k % law.period == 0)
    if law.family is not None:
        return _kernels.score(law.family, e, quadratic_form, moved) >= law.parameter
    seen = e.T.view()
    seen.flags.writeable = False
    delta = np.asarray(law.sends(seen))
    if delta.shape != seen.shape[:1]:
        raise ArgumentError(
            f"policy: {law.name} returned shape {delta.shape} for states of shape {seen.shape}; "
            f"expected {seen.shape[:1]}"
        )
    if delta.dtype != bool:
        raise ArgumentError(f"policy: {law.name} must return booleans, got dtype {delta.dtype}")
    return delta
