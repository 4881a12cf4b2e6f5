"""The solver's grid rules and numerical constants, by solved dimension d."""

from __future__ import annotations

MAX_MEMORY_BYTES = 2**30
"""Refuse grids whose operator would need more memory than this (bytes)."""

MAX_REACHABLE_DIM = 4
"""The largest dimension of the visited subspace R that the solver's rules are set for
(AUTO_SPACING, RESOLVE, ...): n <= 4, or a larger plant whose noise reaches at most 4."""

THETA_CEILING = 1e5
"""The largest price solved, in units of the plant's own scale tr(M Xi) (M the stage
weight). Beyond it the law almost never sends and the value iteration cannot resolve the
difference in doubles, or runs for minutes. See docs/accuracy.md, "The largest price"."""

BLOCK_DIMS = (4,)
"""Dimensions d solved in block coordinates (``grid_maps.real_block_form``): 4^d weights
a node of a general cubic interpolation at Ae become 4 to 16 per block."""

REGION_KINK_DIMS = (3,)
"""Dimensions d whose kink correction, where every axis carries noise, integrates h's dip
over the no-send region as a whole (``region._waiting_weights``, as the attempt rate does)
instead of along the grid's axes (``kink._kink_correction``): on a round region the axes'
correction errs erratically with where the boundary meets their lines near tangency, the
region's converges as s^4. See docs/accuracy.md, "The kink over the no-send region"."""

AUTO_SPACING = {1: 0.1, 2: 0.4, 3: 0.45, 4: 0.5}
"""Grid spacing, in standard deviations of xi per whitened axis, by solved dimension d.
See docs/accuracy.md, "Grid spacing"."""

RESOLVE = {1: 5, 2: 3, 3: 3.5, 4: 3}
"""Nodes per inradius of the no-send region (noise axes), by d, with the kink corrected
along the axes. See docs/accuracy.md, "Nodes per no-send region"."""

REGION_RESOLVE = 2
"""Nodes per inradius of the no-send region where its kink is integrated over it
(REGION_KINK_DIMS, every axis with noise), instead of RESOLVE. See docs/accuracy.md,
"Nodes per no-send region"."""

MAX_REFINEMENT = {1: 100, 2: 6, 3: 2, 4: 2}
"""The resolving spacing is at most this many times finer than the automatic one, by d."""

MAX_POINTS = {1: 20_001, 2: 250_000, 3: 250_000, 4: 2_000_000}
"""Nodes an automatic grid may have, by d (the memory limit applies as well); beyond, the
grid is coarsened and ``Solution.resolved`` is False. See docs/accuracy.md, "Node budget"."""

SINGULAR_SPACING = {2: (0.1, 0.25), 3: (0.25, 0.5), 4: (0.35, 0.28)}
"""(noise axes, unsmoothed axes) spacing when Xi is singular on R, by d, in standard
deviations of xi and of the reachability Gramian. See docs/accuracy.md, "Singular noise"."""

def by_dimension(table: dict, d: int):
    """``table``'s entry for the solved dimension d (a rule above, or any table keyed by
    dimension); beyond its largest key, that key's."""
    return table.get(d, table[max(table)])


_DENSE_ENTRIES = 2**20  # an axis map with at most this many entries (and nodes) is a matrix
_DENSE_NODES = 256
_KERNEL_REACH = 9.0  # standard deviations; the normal tail beyond is below 1e-18
_FFT_ARRAYS = 3  # the correlated smoothing's kernel transform and FFT arrays, in real arrays of its grid
_SPLINE_MARGIN = 6  # output nodes beyond A(box); the spline's boundary effect decays as 0.27^k
_EDGE_TOLERANCE = 1e-6  # edge_mass * theta / J* must stay below this
_EDGE_TOLERANCE_TAIL = 1e-2  # with losses (docs/accuracy.md, "Edge mass with losses")
_BOX_GROWTH = 1.5  # per round of the final grid (whose solves cost)
_PILOT_GROWTH = 1.2  # per round of the pilot (which costs little): a box little larger than needed
_MAX_BOX_ROUNDS = 6
_MAX_PILOT_ROUNDS = 12
_PILOT_SPACING = 1.0
_FINE_PILOT_TOL = 1e-6  # 1-D at this tol or looser: the pilot on the automatic spacing, taken for the final grid
_FINE_PILOT_MARGIN = 1.0  # standard deviations that such a pilot's first box adds (a = 0.9, theta 0.5: 5 was short)
_BOX_MARGIN = 3.0  # standard deviations of xi beyond where the stationary law lives
_XI_RANK_RTOL = 1e-9
_KINK_RESOLVED = 2.0  # the kink correction needs |VoI''| <= this * |VoI'| (per node) at the root
_KINK_EVERY = 3  # iterations per recomputation of the kink correction
_KINK_GAUSS = 3  # Gauss-Legendre points per axis of a cut cell in the kink's quadrature of the no-send region
_KINK_REFRESH = 1e3  # that quadrature's weights are made again for another law, or once the span has fallen this much
_REGION_SPACING = 0.7  # sd of xi: on a coarser grid (coarsened to fit), the kink corrected along the axes instead
_KINK_DIVERGING = 4.0  # VoI's range over its first, beyond which the correction is dropped (``_iterate``)
_KINK_CYCLE = 4  # recomputations of the correction looked back on for a cycle of its corrected edges (``_iterate``)
_KINK_STALL = 20  # recomputations of the correction without halving the span, after which it is frozen
_SPACING_SLACK = 1.25  # re-solve only when the resolving spacing is this much finer
_RATE_RTOL = 1e-6  # the attempt rate's bracket, relative (``_attempt_rate``): its error is 1e-7 or less
_KRYLOV = 10  # GMRES's vectors a cycle, for a fixed law's chain (``fixed_point.affine_fixed_point``)
_PLAIN_STEPS = 8  # plain steps of that chain before GMRES (``fixed_point.affine_fixed_point``)
_RATE_ROUNDING = 64  # ulps of the rate iteration's largest value: the least bracket it can reach (``_attempt_rate``)
_REACH_RTOL = 1e-9  # singular values of the reachability matrix below this (relative) are 0
# The attempt rate's quadrature of the no-send region (``region._waiting_weights``; docs/accuracy.md, "Rates")
_WAITING_ORDER = 5  # the order of its B-splines
_WAITING_GAUSS = 4  # Gauss-Legendre points per axis of a cut cell, across its lines and along them
_SHARE_POWER = 4  # a cut cell's axes take shares |d_a VoI|^p / sum_b |d_b VoI|^p of it
_CUBIC_MARGIN = 0.02  # cells beyond a cut cell's faces within which the root of VoI's cubic on a line is sought
_SECANT_STEPS = 6  # secant steps from it to VoI's own root, after which false position takes over
_ROOT_STEP = 1e-5  # cells: a secant step below this ends a line's root search (its root within about 1e-8 of a cell)
_FACE_CLEARANCE = 4  # nodes from the grid's faces within which the trapezoid rule's weights stay (``_within_the_faces``)
_CHUNK_BYTES = 2**20  # the cut cells it takes at a time hold arrays of about this size, or of a node array's
_THREADED_BYTES = 2**24  # cut cells' arrays from which their moments are computed on ``SOLVE_THREADS`` threads (``region``)
