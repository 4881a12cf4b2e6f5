"""The solved problem (``Solution``) and the solver's refusals."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from workers.errors import WorkersError
from workers.value_iteration.rules import MAX_REACHABLE_DIM, THETA_CEILING


class GridTooLargeError(WorkersError):
    """The requested or automatically chosen grid does not fit in memory."""


class SingularNoiseError(WorkersError):
    """Xi = 0: the mismatch never leaves 0, so there is nothing to schedule."""


class DimensionError(WorkersError):
    """e moves in more than MAX_REACHABLE_DIM dimensions: no grid rules are set for it."""


def voi_of_waiting(waiting, theta: float, J: float, loss: float):
    """VoI = (1 - loss) (N - J*) - theta, from the value of waiting N = e'We + E h(Ae + xi)
    (docs/model.md sections 4 and 8): the gain of sending over waiting; the law sends
    where it is >= 0. Arrays or floats alike."""
    keep = 1.0 - loss
    return keep * waiting - theta - keep * J


def dimension_refusal(reachable_dim: int, n: int) -> str | None:
    """Why a plant whose error moves in ``reachable_dim`` dimensions (of n) is refused;
    None when it is not."""
    if reachable_dim <= MAX_REACHABLE_DIM:
        return None
    return (f"its estimation error moves in {reachable_dim} dimensions (n = {n}); value iteration "
            f"supports at most {MAX_REACHABLE_DIM}: n = 1 to {MAX_REACHABLE_DIM}, or a larger plant whose "
            f"noise reaches a subspace of dimension <= {MAX_REACHABLE_DIM} (docs/model.md section 10)")


def price_scale(problem) -> float:
    """The plant's own scale of theta, tr(M Xi): the expected stage cost of one step's
    noise (M the stage weight; Sigma without the one-step delay)."""
    return float(np.trace(problem.weight @ problem.model.Xi))


def largest_theta(problem) -> float:
    """The largest theta ``solve`` takes for ``problem``'s plant: ``THETA_CEILING`` times
    its scale."""
    return THETA_CEILING * price_scale(problem)


def theta_refusal(problem) -> str | None:
    """Why ``problem``'s theta is refused (over ``largest_theta``); None when it is not."""
    scale = price_scale(problem)
    if problem.theta <= THETA_CEILING * scale or scale <= 0:  # Xi = 0 is refused as singular noise
        return None
    return (f"{problem.theta:.6g} is {problem.theta / scale:.3g} times this plant's scale tr(M Xi) = "
            f"{scale:.6g}; the solver takes prices up to {THETA_CEILING:.0e} times it "
            f"({THETA_CEILING * scale:.6g}): beyond, the law almost never sends and its cost is lost "
            f"in rounding or takes minutes to resolve")


@dataclass(frozen=True)
class Solution:
    """The solved average-cost problem for one system and one theta.

    Attributes
    ----------
    J, J_low, J_high : float
        J* and the bracket J_low <= J* <= J_high of the grid's problem (span stopping
        rule): they bound the J* of the truncated, discretized problem solved, not the
        plant's, from which the grid's error (within 1e-4 where ``resolved``) sets it apart.
    iterations : int
    converged : bool
        Whether the bracket width fell below ``tol`` within ``max_iter`` iterations.
    theta : float
    delay : str
    tol : float
    max_iter : int
    grid : tuple of ndarray
        The axes e_0, ..., e_{n-1} of the grid on which ``h``, ``Eh`` and ``voi`` are given.
    h, Eh, voi : ndarray, shape (len(grid[0]), ..., len(grid[n-1]))
        The relative value h(e), E h(Ae + xi) and VoI(e) on ``grid``, an axis-aligned box
        inside the solved one (the same box when Xi is diagonal): ``on_grid(grid)``,
        computed when one of them is first read (a sweep's cell stores its own grid, and
        on 37^4 nodes they took 2.6 s of the solve).
    eta_low, eta_high : float
        The smallest and the largest e'We on the send boundary VoI(e) = 0, located by
        false position on the spline VoI along every grid edge it crosses. Always
        eta_low <= eta_high; they agree (up to interpolation) exactly when the law is a
        quadratic threshold, and in 1-D. NaN when the boundary does not cross the box.
    edge_mass : float
        Stationary probability, under the computed law, of leaving the solved box.
    points_per_dim : tuple of int
        Nodes per axis of z, length d (and per axis of ``grid`` when d = n).
    half_width : tuple of float
        Half-widths of ``grid`` per axis of e.
    box : tuple of float
        Half-widths of the solved box per axis of z, in standard deviations of xi (along
        the unsmoothed axes of a singular Xi: of the reachability Gramian).
    spacing : tuple of float
        Node spacing per axis of z, in the same units.
    box_rounds : int
        How many boxes the automatic choice solved.
    solve_time : float
        Seconds of wall time.
    xi_rank : int
        r, the rank of Xi: the first r axes of z carry noise and are smoothed.
    reachable_dim : int
        d, the dimension of the subspace R that e visits; the problem is solved on R.
    resolved : bool
        Whether the automatic grid is as fine as its accuracy rules ask (the noise, and
        the no-send region: RESOLVE). False when MAX_REFINEMENT, MAX_POINTS
        or the memory limit stopped the refinement, or when the automatic box ended
        before ``edge_mass`` was negligible (the memory limit kept it from growing, or
        its rounds ran out): J* may then be off by more than 1e-4. Always True for a
        box given by ``half_width``, and for a grid given by ``points_per_dim`` whose box
        grew enough.
    wanted_spacing : tuple of float
        The spacing per axis of z that the rules asked for (in the units of ``spacing``).
    loss : float
        The drop probability of the link (docs/model.md section 8); theta is paid per attempt.
    rate : float
        The stationary attempt rate of the computed law (sends, and every step outside
        the box): the law's own average-cost equation with stage cost 1 an attempt,
        under the same corrected quadrature as J* (``_attempt_rate``). Continuous in
        theta on a fixed grid; it agrees with dJ*/dtheta (the envelope theorem). Measured
        within 2e-5 of an independent reference in 1-D (tests/rate_reference.py), and
        within 4e-4 of dJ*/dtheta in 2-D to 4-D (the stationary pass's rate was 0.2-3.7%
        off in 1-D).
    regulation : float
        The law's regulation cost, the average of (1 - delta gamma) e'We: the distortion
        D = J* - theta rate (docs/model.md section 11).
    tail : ndarray, shape (n, n)
        H = loss (W + A'HA): beyond the box h(e) = const + e'He (0 without loss).
    coordinates : ndarray, shape (n, d)
        e = coordinates @ z: the grid's axes in e (the symmetric square root of Xi when
        Xi is nonsingular). A point e off R is read at its orthogonal projection on R.
    """

    J: float
    J_low: float
    J_high: float
    iterations: int
    converged: bool
    theta: float
    delay: str
    tol: float
    max_iter: int
    grid: tuple
    eta_low: float
    eta_high: float
    edge_mass: float
    points_per_dim: tuple
    half_width: tuple
    box: tuple
    spacing: tuple
    box_rounds: int
    solve_time: float
    xi_rank: int
    reachable_dim: int
    coordinates: np.ndarray
    resolved: bool = True
    wanted_spacing: tuple = ()
    loss: float = 0.0
    rate: float = math.nan
    regulation: float = math.nan
    tail: np.ndarray | None = None
    method: str = (
        "relative value iteration on a whitened grid; separable Gaussian convolution of h "
        "by the trapezoid rule with its kink at the send boundary corrected "
        "(Euler-Maclaurin, the axes' corrections shared by the boundary's normal), "
        "cubic-spline interpolation of E h at Ae; "
        "the law sends outside the box; its attempt rate the fixed law's average attempt count "
        "under the same quadrature, the send indicator's jump corrected as the kink is"
    )
    _operator: "_Operator" = field(repr=False, default=None)
    _coefficients: np.ndarray = field(repr=False, default=None)
    _tail_constant: float = field(repr=False, default=math.nan)
    @functools.cached_property
    def _display(self) -> dict:
        """h, Eh and voi on ``grid``, computed when one of them is first read (not a field:
        ``dataclasses.replace`` does not carry it over to another grid)."""
        return dict(zip(("h", "Eh", "voi"), self.on_grid(self.grid)))

    @property
    def h(self) -> np.ndarray:
        return self._display["h"]

    @property
    def Eh(self) -> np.ndarray:
        return self._display["Eh"]

    @property
    def voi(self) -> np.ndarray:
        return self._display["voi"]

    def expected_h(self, e: np.ndarray) -> np.ndarray:
        """E h(Ae + xi) at points ``e`` of shape (..., n); NaN beyond the output grid."""
        return self._operator.expected_h_at(self._coefficients, np.asarray(e, dtype=float))

    def value_of_information(self, e: np.ndarray) -> np.ndarray:
        """VoI(e) = (1 - loss) (e'We + E h(Ae + xi) - J*) - theta at points of shape (..., n)."""
        e = np.asarray(e, dtype=float)
        _, voi = self._operator.inside_and_voi(self._coefficients, e, self.theta, self.J)
        return voi

    def on_grid(self, grid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """h, E h(Ae + xi) and VoI on the axis-aligned grid with axes ``grid`` (n 1-D arrays).

        Points outside the solved box get h = theta (the law sends there; with losses
        the quadratic tail const + e'He) and NaN for E h and VoI.

        Returns
        -------
        h, Eh, voi : ndarray, shape (len(grid[0]), ..., len(grid[n-1]))
        """
        mesh = np.stack(np.meshgrid(*grid, indexing="ij"), axis=-1)
        inside = self._operator.inside(mesh)
        Eh = np.where(inside, self.expected_h(mesh), np.nan)
        quad = self._operator.coordinates.quadratic(mesh)
        # h = min(N - J, theta - loss J + loss N) with N = e'We + E h(Ae + xi) (docs/model.md
        # section 8): flat at theta on the send region without losses.
        waiting = quad + Eh - self.J
        outside = self.theta if not self.loss else self._tail_constant + self._operator.tail_at(mesh)
        h = np.where(inside, np.minimum(self.theta + self.loss * waiting, waiting), outside)
        return h, Eh, voi_of_waiting(quad + Eh, self.theta, self.J, self.loss)

    def policy(self, e: np.ndarray) -> np.ndarray:
        """Whether to send at ``e`` (shape (..., n)): VoI(e) >= 0, and always outside the box.

        Returns
        -------
        ndarray of bool, shape (...)
        """
        return self._operator.sends(self._coefficients, np.asarray(e, dtype=float), self.theta, self.J)
