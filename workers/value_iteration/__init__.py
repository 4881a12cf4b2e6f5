"""Relative value iteration for the average-cost scheduling problem (docs/model.md sections 3-4).

The Bellman operator is

    (T h)(e) = min{ theta + E h(xi),  e'We + E h(Ae + xi) },    xi ~ N(0, Xi),

with W = M (one-step delay) or Sigma (delay "none"). It is applied matrix-free:

1. The grid lives in whitened coordinates z = Xi^-1/2 e, where the noise is N(0, I)
   and the Gaussian convolution F = h * N(0, I) is separable. Along each axis it is
   computed by the trapezoid rule, whose error is spectrally small on the smooth
   parts of h and O(spacing^2) only at its kink (the send boundary); that part is
   cancelled by node values from the Euler-Maclaurin formula, shared among the axes by
   the send boundary's normal (``_kink_correction``).
2. F is smooth, so E h(Ae + xi) = F(Ae) is read off a cubic spline of F on an output
   grid that covers A applied to the box.
3. Outside the box the law sends: its value is the value of sending, kept as one
   extra state, so the truncated problem is itself an average-cost problem and the
   span bracket min(Th - h) <= J* <= max(Th - h) applies to it.

The box and the spacing are chosen automatically when not given: the spacing follows
the spread of xi, the box grows until the stationary probability of leaving it
(``edge_mass``) is negligible against J*/theta.

Singular Xi (rank r < n: p < n, or singular W, V). Without a send e moves in the
reachable subspace R of (A, Xi^1/2), and a send restarts it in range(Xi), so only R is
visited. When dim R = d < n the problem is solved exactly on R (coordinates a = V'e for
an orthonormal basis V of R). On R, the grid coordinates z have their first r axes
along range(Xi), whitened, and the other d - r axes along a complement, scaled by the
spread that A carries into them (the d-step reachability Gramian); the convolution
smooths the first r axes only, and E h(Ae + xi) is still a spline of it at Ae.

Four dimensions (docs/model.md section 10; d in BLOCK_DIMS). z are
block coordinates instead (``grid_maps.real_block_form``): A_white is block diagonal, so
the spline at Az is a product of 1-D and 2-D maps (``grid_maps.BlockInterpolation``: 4
or 16 weights a node per block, not 256). Where xi is correlated across the blocks, the
smoothing is one convolution with the correlated density by FFT
(``grid_maps.CorrelatedSmoothing``), else it stays separable. Two nearly parallel real
eigenvectors, which xi spans only together, make one 2-D block. For a singular Xi (r < d)
z are triangular coordinates (``grid_maps.triangular_form``): A's eigenvectors sheared so
that xi is white on the first r axes and 0 on the others, which span an A-invariant
subspace; A_white is then block lower triangular, each block's map also spans the axes
before it, and the smoothing is separable along the noise axes only, as in 2-D and 3-D. A
defective or ill-conditioned A keeps the whitened coordinates.

The package, one job a module, each importing only those above it:

- ``rules``: the grid rules by solved dimension and the numerical constants;
- ``solution``: ``Solution`` and the refusals (``GridTooLargeError``, ...);
- ``coordinates``: the visited subspace and the grid's coordinates (``_Coordinates``);
- ``grid``: the box, the spacing, their memory and the least grid (``least_grid``);
- ``fixed_point``: a fixed law's chain solved to its fixed point by GMRES (``affine_fixed_point``);
- ``bellman``: the operator on one box and its transpose (``_Operator``);
- ``kink``: the trapezoid rule's kink and jump corrections at the send boundary;
- ``boundary``: the send boundary's points and the extremes of e'We on it;
- ``region``: the no-send region's quadrature, for the attempt rate and the 3-D kink (``_waiting_weights``);
- ``reuse``: what a run of solves of one system shares (``Reuse``);
- ``threshold``: a scalar plant on a lossless link, solved as its threshold law's renewal equations;
- ``solver``: ``solve``, its iterations and rounds.
"""

from __future__ import annotations

from workers.value_iteration.bellman import _AxisMap, _Operator
from workers.value_iteration.coordinates import _Coordinates
from workers.value_iteration.grid import (LeastGrid, _format_box, _format_bytes, _initial_half_width, _odd_points,
                                          _out_center, least_grid, memory_estimate)
from workers.value_iteration.kink import _kink_correction
from workers.value_iteration.reuse import Reuse
from workers.value_iteration.rules import (AUTO_SPACING, BLOCK_DIMS, MAX_MEMORY_BYTES, MAX_POINTS, MAX_REACHABLE_DIM,
                                           MAX_REFINEMENT, RESOLVE, SINGULAR_SPACING, THETA_CEILING, by_dimension)
from workers.value_iteration.solution import (DimensionError, GridTooLargeError, SingularNoiseError, Solution,
                                              dimension_refusal, largest_theta, theta_refusal, voi_of_waiting)
from workers.value_iteration.solver import _attempt_rate, _iterate, _send_share, _Truncation, solve

__all__ = ["Solution", "solve", "Reuse", "least_grid", "LeastGrid", "memory_estimate", "GridTooLargeError",
           "SingularNoiseError", "DimensionError", "MAX_MEMORY_BYTES", "MAX_REACHABLE_DIM", "BLOCK_DIMS", "THETA_CEILING",
           "largest_theta"]
