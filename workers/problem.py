"""The scheduling problem one cell solves: the derived model, theta, the delay and the loss.

``Problem`` is validated once, when it is built; value iteration and every Monte Carlo
estimator take it (docs/model.md sections 3 and 8). A lossy link drops each transmission
independently with probability ``loss`` and acknowledges at once, so the effective
reset is delta * gamma with gamma ~ Bernoulli(1 - loss):

    e[k+1] = (1 - delta gamma) A e[k] + xi[k],   g(e, delta) = theta delta + (1 - delta gamma) e'We.

theta is paid per attempt. Even "always send" has a finite cost only when
loss * rho(A)^2 < 1, so a loss at or beyond the critical drop probability 1/rho(A)^2 is
refused before anything runs.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from workers.errors import ArgumentError, WorkersError
from workers.model import Model, _check_delay

__all__ = ["Problem", "CriticalLossError", "check_theta", "check_loss", "check_problem", "tail_weight"]


class CriticalLossError(WorkersError):
    """loss * rho(A)^2 >= 1: no schedule has a finite cost (docs/model.md section 8)."""


def check_theta(theta) -> float:
    """theta as a float; refused unless a finite number > 0."""
    if isinstance(theta, (bool, np.bool_)) or not isinstance(theta, (int, float, np.floating, np.integer)):
        raise ArgumentError(f"theta: must be a number, got {theta!r}")
    value = float(theta)
    if not (math.isfinite(value) and value > 0):
        raise ArgumentError(f"theta: must be finite and > 0, got {theta!r}")
    return value


def check_loss(loss) -> float:
    """loss as a float; refused unless a number in [0, 1)."""
    if isinstance(loss, (bool, np.bool_)) or not isinstance(loss, (int, float, np.floating, np.integer)):
        raise ArgumentError(f"loss: must be a number in [0, 1), got {loss!r}")
    value = float(loss)
    if not (0.0 <= value < 1.0):
        raise ArgumentError(f"loss: must be in [0, 1), got {loss!r}")
    return value


@dataclass(frozen=True)
class Problem:
    """One scheduling problem: what a (system, theta) cell solves and simulates.

    Parameters
    ----------
    model : Model
        The derived matrices of one plant.
    theta : float
        Price of one transmission attempt, > 0.
    delay : {"one-step", "none"}
        The stage weight is M with the one-step delay, Sigma without it.
    loss : float
        Probability in [0, 1) that a transmission is lost (acknowledged at once).

    Raises
    ------
    ArgumentError
        For a bad theta, delay or loss.
    CriticalLossError
        When loss * rho(A)^2 >= 1.
    """

    model: Model
    theta: float
    delay: str = "one-step"
    loss: float = 0.0

    def __post_init__(self):
        if not isinstance(self.model, Model):
            raise ArgumentError(f"model: must be a derived Model, got {type(self.model).__name__}")
        object.__setattr__(self, "theta", check_theta(self.theta))
        _check_delay(self.delay)
        object.__setattr__(self, "loss", check_loss(self.loss))
        rho = float(np.max(np.abs(np.linalg.eigvals(self.model.plant.A))))
        if self.loss > 0 and self.loss * rho**2 >= 1:
            raise CriticalLossError(
                f"loss: {self.loss:.12g} reaches the critical drop probability 1/rho(A)^2 = "
                f"{1 / rho**2:.3g} (rho(A) = {rho:.4g}): even sending at every step has an "
                f"unbounded cost"
            )

    @property
    def n(self) -> int:
        return self.model.n

    @property
    def weight(self) -> np.ndarray:
        """The stage weight W of e: M with the one-step delay, Sigma without it."""
        return self.model.weight(self.delay)

    @property
    def base(self) -> float:
        """The part of Psi that no schedule changes: Psi = base + J."""
        return self.model.base_for(self.delay)

    @functools.cached_property
    def tail(self) -> np.ndarray:
        """H with H = loss (W + A'HA), shape (n, n): under "always send" h(e) = const + e'He."""
        return tail_weight(self.model.plant.A, self.weight, self.loss)

    def at(self, theta: float) -> "Problem":
        """The same problem at another theta."""
        return Problem(self.model, theta, self.delay, self.loss)

    def lossless(self) -> "Problem":
        """The lossless problem at theta / (1 - loss): the one a scheduler that ignores the
        loss solves (its law, run on this link, is ``voi_lossless``)."""
        return Problem(self.model, self.theta / (1.0 - self.loss), self.delay)


def tail_weight(A: np.ndarray, weight: np.ndarray, loss: float) -> np.ndarray:
    """H = loss (W + A'HA) (a discrete Lyapunov equation; 0 without loss), shape of ``weight``.

    Under "always send" the relative value is h(e) = const + e'He: a lost attempt pays
    e'We and leaves Ae + xi. Solvable exactly when loss * rho(A)^2 < 1.
    """
    if not loss:
        return np.zeros_like(weight)
    H = scipy.linalg.solve_discrete_lyapunov(math.sqrt(loss) * A.T, loss * weight)
    return (H + H.T) / 2


def check_problem(problem) -> Problem:
    """``problem`` itself; refused unless a ``Problem`` (the numerics take nothing else)."""
    if not isinstance(problem, Problem):
        raise ArgumentError(
            "problem: must be a workers.problem.Problem (build one with Problem(derive(plant), "
            f"theta=...)), got {type(problem).__name__}"
        )
    return problem
