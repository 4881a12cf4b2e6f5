"""The solver's grid rules and numerical constants, by solved dimension d."""

from __future__ import annotations

MAX_MEMORY_BYTES = 2**30
"""Refuse grids whose operator would need more memory than this (bytes)."""

MAX_REACHABLE_DIM = 4
"""The largest dimension of the visited subspace R that the solver's rules are set for
(AUTO_SPACING, RESOLVE, ...): n <= 4, or a larger plant whose noise reaches at most 4."""

BLOCK_DIMS = (4,)
"""Dimensions d solved in block coordinates (``grid_maps.real_block_form``): 4^d weights
a node of a general cubic interpolation at Ae become 4 to 16 per block."""

AUTO_SPACING = {1: 0.1, 2: 0.4, 3: 0.5, 4: 0.5}
"""Grid spacing, in standard deviations of xi per whitened axis, by solved dimension d.
With the kink correction (``_kink_correction``) J* is within 7e-5 of a grid 4 to 5
times finer at this spacing where the no-send region's inradius is above 1 sd
(measured on the systems of tests/test_regimes.py and the paper's example). In 4-D
(block coordinates, the normal's kink shares) on the isotropic plant a = 0.9, theta = 1
(inradius 1.4 sd), box +-6 sd: 5.8e-5 off the radial reference at 0.5 sd, 4.5e-5 at
0.4, 2.4e-5 at 0.33, for 1, 2 and 5 times the work."""

RESOLVE = {1: 5, 2: 3, 3: 3, 4: 3}
"""Nodes per inradius of the no-send region (noise axes), by d. Where the region
spans few nodes the kink, not the noise, sets the error (docs/model.md section 4); with the
correction, at this many nodes J* is within 6e-5 of a grid 4 to 5 times finer down to
an inradius of 0.2 standard deviations (measured as above). In 3-D (the normal's kink
shares) the rotated isotropic plants a = 1.2, theta = 3 and a = 1.1, theta = 1 were 1.0e-3
and 2.0e-4 off the radial reference at 2 nodes per inradius, 1.4e-4 and 5.1e-6 at 3, and
tests/systems.py three_state kept its grids (the same J* and time), so 3. In 4-D the isotropic plant
a = 1.2, theta = 3 (inradius 0.93 sd) was 2.8e-4 off the radial reference at 2 nodes per
inradius and 7.4e-5 at 0.42 sd (the finest MAX_POINTS allowed), so 3. An inradius of
0.3 sd (a = 1.2, theta = 0.3) holds the origin node alone at any spacing MAX_POINTS allows,
and the whole region moves J* by 3.1e-4: on a box of +-5 sd J* swings from +5.7e-6 to
-2.8e-4, -1.7e-4, -8.5e-5 and +1.7e-5 at 0.5, 0.4, 0.33, 0.29 and 0.25 sd, and the solve,
its box grown to +-7.5 sd by an edge mass at the tolerance, is 2.8e-4 off at 0.42 sd
(``resolved`` False)."""

MAX_REFINEMENT = {1: 100, 2: 6, 3: 2, 4: 2}
"""The resolving spacing is at most this many times finer than the automatic one, by d."""

MAX_POINTS = {1: 20_001, 2: 250_000, 3: 250_000, 4: 2_000_000}
"""Nodes an automatic grid may have, by d (the memory limit applies as well). Where the
rules above ask for more, the grid is coarsened to fit and ``Solution.resolved`` is False.
In 4-D a 37^4 grid (1.9 million nodes, separable smoothing) took 14-19 s of CPU a solve
and about 0.5 GB by memory_estimate; 2 million keeps the batch reactor's correlated grid under 1 GB."""

SINGULAR_SPACING = {2: (0.1, 0.25), 3: (0.25, 0.5), 4: (0.35, 0.28)}
"""(noise axes, unsmoothed axes) spacing when Xi is singular on R, by d: in standard
deviations of xi along the noise axes and of the reachability Gramian along the others.
The noise axes need the finer spacing: h keeps its kink along the unsmoothed axes.
In 4-D (triangular coordinates), measured on the batch reactor with its two outputs (Xi of
rank 2 on R of dimension 4) at theta 0.1, box fixed: J* settled at 0.3 sd on the noise
axes (0.21 moved it by 1e-5) and 0.56 Gramian sd on the others (0.4 moved it by 1.6e-5),
but was 6e-4 low at 0.8 Gramian sd, so the unsmoothed axes need about as fine a spacing
as the noise axes. Such a grid has 7 million nodes (2.3 GB); within MAX_POINTS the
automatic one is coarsened by a common factor to at most twice this spacing, which
0.28 keeps at 0.56 on the unsmoothed axes (0.35 on the noise axes leaves their
refinement for the no-send region to RESOLVE): J* is then 7e-4 (theta 0.05) and 1.1e-3
(theta 0.1) above that finer grid, and the law simulates to it within 1 se
(tests/test_four_states.py)."""

_DENSE_ENTRIES = 2**20  # an axis map with at most this many entries (and nodes) is a matrix
_DENSE_NODES = 256
_KERNEL_REACH = 9.0  # standard deviations; the normal tail beyond is below 1e-18
_FFT_ARRAYS = 3  # the correlated smoothing's kernel transform and FFT arrays, in real arrays of its grid
_SPLINE_MARGIN = 6  # output nodes beyond A(box); the spline's boundary effect decays as 0.27^k
_EDGE_TOLERANCE = 1e-6  # edge_mass * theta / J* must stay below this
# With losses the quadratic tail is the value of sending beyond the box, exact but for
# the rare return of an undelivered state into the box: at an edge mass of 7e-4, J* moved
# by under 1e-8 (relative) when the box tripled (a scalar and a 2-D plant with a stable
# mode, the coupled plant; theta 0.1 and 1, loss 0.3). At this tolerance (edge masses up
# to 8.5e-3) J* moved by at most 2e-6 when the box doubled (the paper's and the coupled
# plant, three thetas each, loss 0.1 and 0.3), and the solve took 2-3 boxes, not 6.
_EDGE_TOLERANCE_TAIL = 1e-2
_BOX_GROWTH = 1.5  # per round of the final grid (whose solves cost)
_PILOT_GROWTH = 1.2  # per round of the pilot (which costs little): a box little larger than needed
_MAX_BOX_ROUNDS = 6
_MAX_PILOT_ROUNDS = 12
_PILOT_SPACING = 1.0
_BOX_MARGIN = 3.0  # standard deviations of xi beyond where the stationary law lives
_XI_RANK_RTOL = 1e-9
_KINK_RESOLVED = 2.0  # the kink correction needs |VoI''| <= this * |VoI'| (per node) at the root
_KINK_EVERY = 3  # iterations per recomputation of the kink correction
_KINK_DIVERGING = 4.0  # VoI's range over its first, beyond which the correction is dropped (``_iterate``)
_KINK_STALL = 20  # recomputations of the correction without halving the span, after which it is frozen
_SPACING_SLACK = 1.25  # re-solve only when the resolving spacing is this much finer
_RATE_RTOL = 1e-6  # the attempt rate's bracket, relative (``_attempt_rate``): its error is 1e-7 or less
_REACH_RTOL = 1e-9  # singular values of the reachability matrix below this (relative) are 0
