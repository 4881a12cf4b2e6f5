"""The dataset's names: its dims, coordinates and variables (docs/dataset.md).

A leaf module with no imports, so that both sides name the variables from one list:
``storage.dataset`` lays them out, ``workers.tasks`` fills them, and the sweep file keeps
them from being taken by a template's parameters (``service.sweepfile``). Each mapping
gives a variable's name and its description, the ``description`` attribute it is
stored with.
"""

__all__ = [
    "PARAMETER_ROLE",
    "LOSS",
    "SIZES",
    "POINTS",
    "DIMS",
    "SYSTEM_MATRICES",
    "SYSTEM_SCALARS",
    "CELL_SCALARS",
    "CELL_FLAGS",
    "LATER_CELL_VARIABLES",
    "GRID_FUNCTIONS",
    "POLICY_RESULTS",
    "CURVES",
    "CLOSED_LOOP",
    "CHANNEL_DIMS",
    "CHANNEL_BUDGET",
    "CHANNEL_LOOPS",
    "CHANNEL_BOUND",
    "CHANNEL_COSTS",
    "CHANNEL_RATES",
    "CHANNEL_DONE",
    "CHANNEL_JOINT",
    "CHANNEL_JOINT_LAW",
    "CHANNEL_JOINT_VOI",
    "JOINT_DIMS",
    "JOINT_PLANE_HALF_WIDTH",
    "JOINT_PLANE_POINTS",
    "JOINT_LAW_UNSET",
    "CHANNEL_VARIABLES",
    "VARIABLES",
    "QUERY_NAMES",
    "RATE",
    "CELL_AXES",
    "cell_dim",
    "OPTIMAL_RATE",
    "RATE_THETA",
    "RATE_POLICY",
]

PARAMETER_ROLE = "plant parameter"
"""The ``role`` attribute of a parameter coordinate."""

SYSTEM_MATRICES = {
    "A": "state transition matrix",
    "B": "input matrix",
    "C": "output matrix",
    "W": "process noise covariance",
    "V": "measurement noise covariance",
    "Q": "state weight",
    "R": "input weight",
    "S": "LQR Riccati solution",
    "L": "LQR gain, u = -L xc",
    "Sigma": "L'GL, stage weight of the delay-free variant",
    "M": "A' Sigma A, stage weight with the one-step delay",
    "P_prior": "Kalman prediction covariance",
    "P_post": "Kalman filtering covariance, covariance of x - xs",
    "K": "steady Kalman gain",
    "Xi": "covariance of the mismatch noise xi",
}
SYSTEM_SCALARS = {
    "base": "tr(SW) + tr(M P_post) + tr(Sigma W): the part of Psi no schedule changes",
}
CELL_SCALARS = {
    "J_opt": "J*, optimal average scheduling cost from value iteration (a scalar plant on a lossless "
             "link: from its threshold law's renewal equations)",
    "J_low": "lower end of the value-iteration bracket of the grid problem's J* (not of the "
             "plant's: where vi_resolved, J_opt is within about 1e-4 of that; a scalar plant on a "
             "lossless link: J_opt less its quadrature's estimated error)",
    "J_high": "upper end of the value-iteration bracket of the grid problem's J* (not of the "
              "plant's: where vi_resolved, J_opt is within about 1e-4 of that; a scalar plant on a "
              "lossless link: J_opt plus its quadrature's estimated error)",
    "Psi_opt": "base + J_opt, optimal total average cost",
    "vi_iterations": "value-iteration iterations (a scalar plant on a lossless link: thresholds solved)",
    "edge_mass": "stationary probability, under the computed law, of leaving the solved box (0 for a "
                 "scalar plant on a lossless link, solved on the whole line)",
    "eta_low": "smallest e'Me on the interpolated VoI = 0 boundary of the send region",
    "eta_high": "largest e'Me on the interpolated VoI = 0 boundary of the send region",
}
OPTIMAL_RATE = {
    "rate_opt": "the optimal law's attempt rate (in a sweep by rate: the target it meets, "
                "mixing the two laws at a jump of the rate)",
    "regulation_opt": "the optimal law's regulation cost, J_opt - theta rate_opt",
}
"""The optimal law's point of the distortion-transmission frontier (docs/model.md section 11)."""
CELL_FLAGS = {
    "vi_converged": "value iteration met its tolerance",
    "vi_resolved": "value iteration's automatic grid is as fine as its accuracy rules ask "
                   "(where False, a bound stopped it, or its box ended with edge_mass not negligible, "
                   "and J_opt may be off by more than 1e-4)",
    "done": "the cell is finished; trust its values only where this is True",
}
LATER_CELL_VARIABLES = frozenset({"vi_resolved", *OPTIMAL_RATE})
"""Cell variables added after stores were first laid out: a store laid out without one
takes its cells without it (``Schema.prepare_cell``), so that it still resumes."""
GRID_FUNCTIONS = {
    "h": "relative value function h(e) on the grid",
    "Eh": "E h(Ae + xi) on the grid",
    "voi": "value of information VoI(e) on the grid; send where >= 0",
}
POLICY_RESULTS = {
    "cost": "Monte Carlo average cost J at the policy's best parameter (attrs methods: how)",
    "cost_std": "standard deviation of one run's average cost over horizon steps",
    "cost_se": "standard error of the average cost",
    "rate": "average transmission rate",
    "regulation": "average of (1 - delta) e'Me; cost = theta * rate + regulation",
    "param": "the policy's best parameter (eta, or N for periodic; NaN when it has none)",
}
CURVES = {
    "curve_param": "searched parameter values",
    "curve_cost": "average cost along the search curve",
    "curve_rate": "transmission rate along the search curve",
    "curve_regulation": "regulation cost along the search curve",
}
CLOSED_LOOP = {
    "cl_psi": "closed-loop simulated total average cost Psi",
    "cl_psi_se": "standard error of cl_psi",
    "cl_lqg": "closed-loop average of x'Qx + u'Ru (cl_psi = cl_lqg + theta * cl_rate)",
    "cl_rate": "closed-loop transmission rate",
}

# Many loops on one channel (docs/model.md section 9): variables over the channel's own dims.
CHANNEL_BUDGET = {
    "channel_theta": "theta*(R): the price at which the loops' VoI laws attempt R transmissions "
                     "a step in all",
    "channel_regulation": "the least total regulation cost at budget R: the sum over loops of "
                          "J_i*(theta*) - theta* rate_i(theta*)",
}
CHANNEL_LOOPS = {
    "channel_rate": "each loop's stationary attempt rate at theta*(R)",
    "channel_loop_regulation": "each loop's regulation cost J_i*(theta*) - theta* rate_i at theta*(R)",
}
CHANNEL_BOUND = {
    "channel_bound": "a lower bound on the total regulation cost of every scheduler of m slots "
                     "(the budget solution at R = m)",
}
CHANNEL_COSTS = {
    "channel_cost": "the channel scheduler's simulated total regulation cost with m slots",
    "channel_cost_se": "standard error of channel_cost",
}
CHANNEL_RATES = {
    "channel_rates": "each loop's attempt rate under the channel scheduler with m slots",
}
CHANNEL_JOINT = {
    "channel_joint": "the exact optimum of one slot for the two loops (docs/model.md section 12): the "
                     "least total regulation cost of any scheduler that sends at most one loop a step",
    "channel_joint_cost": "the joint optimum's law simulated on the schedulers' common random numbers: "
                          "its total regulation cost",
    "channel_joint_se": "standard error of channel_joint_cost",
}
"""A channel with ``joint``: scalars, beside the channel's other variables."""
JOINT_DIMS = ("joint_s1", "joint_s2")
"""The dims of the joint law's plane, each a coordinate of the same name: loop i's error in
standard deviations of its noise xi_i along its most-weighted axis."""
JOINT_PLANE_HALF_WIDTH = 6.0
"""The plane spans -6..6 standard deviations of each loop's noise."""
JOINT_PLANE_POINTS = 121
"""Points along each dim of the plane (a step of 0.1 sd)."""
JOINT_LAW_UNSET = -1
"""channel_joint_law's fill value until the channel is written (an int8 has no NaN)."""
CHANNEL_JOINT_LAW = {
    "channel_joint_law": "the joint optimum's law of one slot on the plane (joint_s1, joint_s2): 0 nobody "
                         "sends, 1 loop 1 (the first system), 2 loop 2. Loop i's error is joint_s{i} "
                         "standard deviations of its noise along the principal axis of its stage weight "
                         "(the eigenvector of its largest eigenvalue), its other axes at 0 (for a scalar "
                         "loop, e_i = joint_s{i} sd(xi_i)); -1 until the channel is written",
}
"""A channel with ``joint``: the law over JOINT_DIMS, int8 (docs/model.md section 12)."""
CHANNEL_JOINT_VOI = {
    "channel_joint_voi_switch": "VoI_1(e1) - VoI_2(e2) on the plane of channel_joint_law, each loop's VoI "
                                "at theta*(1) (the budget solution of one send a step): voi_index sends "
                                "loop 1 where it is > 0 and loop 2 where it is < 0, so its 0 level is "
                                "voi_index's switching curve",
}
"""A channel with ``joint``: voi_index's ranking over JOINT_DIMS, beside the joint law."""
CHANNEL_DONE = "channel_done"
"""The flag set once every channel variable is written (a scalar): trust them only then."""
CHANNEL_DIMS = ("budget", "slots", "channel_policy")
"""The dims a sweep with a channel adds; each is a coordinate of the same name."""
CHANNEL_VARIABLES = frozenset({*CHANNEL_BUDGET, *CHANNEL_LOOPS, *CHANNEL_BOUND, *CHANNEL_COSTS,
                               *CHANNEL_RATES})
"""The channel's values, written together by ``ResultStore.write_channel`` (CHANNEL_DONE last),
with CHANNEL_JOINT's, CHANNEL_JOINT_LAW's and CHANNEL_JOINT_VOI's when the channel asks for
``joint``."""

LOSS = "loss"
"""The coordinate along ``system`` holding each system's drop probability (0 when lossless).
Where the systems' losses differ it is a parameter of the sweep (role ``PARAMETER_ROLE``)."""

STATES = "n_states"
"""The coordinate of ``SIZES`` holding each system's n."""

SIZES = {
    STATES: "the system's state dimension n: its grid functions use g0..g{n-1}",
    "n_inputs": "the system's input dimension m",
    "n_outputs": "the system's output dimension p",
}
"""The coordinates along ``system`` holding each system's n, m and p, so that systems of
different sizes share one dataset (``storage.dataset``, "Systems of different sizes")."""

POINTS = "n_points"
"""The coordinate along ``system`` holding the points per grid axis its cells store (a
system of fewer points than a grid dim holds is padded at the end)."""

DIMS = ("system", "theta", "policy", "k", "row", "col")
"""The dims of every dataset, besides the grid dims g0..g{n-1} (a sweep by rate has
``rate`` in place of ``theta``)."""

RATE = "rate"
"""The cell dim of a sweep by rate (docs/model.md section 11), in place of ``theta``."""

CELL_AXES = ("theta", RATE)
"""The names the second cell dim may have: a sweep is by theta or by rate."""


def cell_dim(dims) -> str:
    """The cell dim among ``dims`` (any container of dim names): ``rate`` or ``theta``."""
    return RATE if RATE in dims else "theta"


RATE_THETA = {
    "theta": "the price theta(r) at which the optimal law's attempt rate meets the target rate",
}
"""A sweep by rate's cell variable: theta, a coordinate in a sweep by theta."""

RATE_POLICY = {"law_rate": POLICY_RESULTS["rate"] + ", at the target rate"}
"""In a sweep by rate, ``rate`` names the dim: each law's simulated rate is ``law_rate``."""

VARIABLES = frozenset({
    *SYSTEM_MATRICES, *SYSTEM_SCALARS, *CELL_SCALARS, *OPTIMAL_RATE, *CELL_FLAGS, *GRID_FUNCTIONS,
    *POLICY_RESULTS, *CURVES, *CLOSED_LOOP, *CHANNEL_VARIABLES, *CHANNEL_JOINT, *CHANNEL_JOINT_LAW, *CHANNEL_JOINT_VOI,
    CHANNEL_DONE,
    *RATE_POLICY,
})
"""Every variable of the dataset, besides the grid coordinates grid_e0..grid_e{n-1}."""

QUERY_NAMES = frozenset({"format"})
"""The REST data route's own query parameters: no coordinate may take these names."""
