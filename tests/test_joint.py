"""Two loops on one slot, solved exactly (docs/model.md section 12)."""
import math

import numpy as np
import pytest

from tests.independent import dense_joint_reference, radial_joint_reference, richardson
from tests.references import isotropic_plant
from tests.systems import paper_plant, scalar_plant
from workers.channel import SCHEDULERS, BudgetSolver, schedules
from workers.joint import (JointError, joint_refusal, law_on_plane, paired, principal_axis, round_robin_regulation,
                           simulate_joint, solve_joint, voi_switch_on_plane)
from workers.model import Plant, derive
from workers.problem import Problem
from workers.value_iteration import DimensionError

UNSTABLE = derive(scalar_plant())  # a = 1.2
STABLE = derive(Plant(A=0.9, B=1.0, C=1.0, W=0.02, V=0.01, Q=1.0, R=1.0))


def loops(losses=(0.0, 0.0)):
    return [Problem(UNSTABLE, 1.0, loss=losses[0]), Problem(STABLE, 1.0, loss=losses[1])]


_SOLVED = {}


def solved(theta=0.0, losses=(0.0, 0.0)):
    key = (theta, losses)
    if key not in _SOLVED:
        _SOLVED[key] = solve_joint(loops(losses), theta)
    return _SOLVED[key]


def dense(theta, losses, box):
    """The dense reference at cells of 0.1 and 0.05 sd, and its Richardson extrapolation
    (its error falls as the cell width squared)."""
    coarse = dense_joint_reference([UNSTABLE, STABLE], theta, box, 0.1, losses=losses)
    fine = dense_joint_reference([UNSTABLE, STABLE], theta, box, 0.05, losses=losses)
    return coarse, fine, fine.J + (fine.J - coarse.J) / 3


@pytest.mark.parametrize("theta, losses", [(0.0, (0.0, 0.0)), (0.05, (0.0, 0.0)), (0.0, (0.0, 0.2))],
                         ids=["free-slot", "priced", "loss-on-loop-2"])
def test_the_joint_optimum_of_two_scalar_loops_matches_a_dense_reference(theta, losses):
    solution = solved(theta, losses)
    assert solution.converged and solution.J_high - solution.J_low < 1e-8
    coarse, fine, reference = dense(theta, losses, [max(w, 8.0) for w in solution.box])
    assert abs(fine.J - coarse.J) < 1e-5  # the reference has converged in its cell width
    assert solution.J == pytest.approx(reference, abs=1e-5)
    # the law: the dense cells' actions where the reference's margin is clear of a tie
    c1, c2 = fine.centers
    e1, e2 = np.meshgrid(c1, c2, indexing="ij")
    near = (np.abs(e1) < 3 * math.sqrt(UNSTABLE.Xi[0, 0])) & (np.abs(e2) < 3 * math.sqrt(STABLE.Xi[0, 0]))
    law = solution.policy(e1[..., None], e2[..., None])
    assert np.mean(law[near] != fine.send[near]) < 0.02
    if theta == 0:
        assert solution.idle == 0 and solution.rates.sum() == pytest.approx(1.0, abs=1e-7)  # less the mass out of the box
    else:
        assert np.any(law[near] == 0) and 0.3 < solution.idle < 0.7  # nobody sends near e = 0
        assert solution.regulation == pytest.approx(solution.J - theta * solution.rates.sum())


def test_the_loss_is_the_lossy_loops_own():
    """Loss on loop 2 (stable) and on loop 1 (unstable) are different problems."""
    on_two = solved(0.0, (0.0, 0.2)).J
    on_one = solve_joint(loops((0.2, 0.0)), 0.0).J
    assert abs(on_two - on_one) > 1e-4
    assert on_one > on_two > solved(0.0).J


def test_swapping_the_loops_swaps_the_law_and_keeps_J():
    solution = solved(0.05)
    swapped = solve_joint(loops()[::-1], 0.05)
    assert swapped.J == pytest.approx(solution.J, rel=1e-9, abs=1e-12)
    assert np.allclose(swapped.rates[::-1], solution.rates, atol=1e-6)
    rng = np.random.default_rng(1)
    e1 = rng.normal(0, 3 * math.sqrt(UNSTABLE.Xi[0, 0]), (2000, 1))
    e2 = rng.normal(0, 3 * math.sqrt(STABLE.Xi[0, 0]), (2000, 1))
    law, law_swapped = solution.policy(e1, e2), swapped.policy(e2, e1)
    relabel = np.array([0, 2, 1])[law_swapped]
    assert np.mean(law != relabel) < 0.005  # ties at a node's rounding only


def test_two_identical_loops_share_the_slot_equally_and_symmetrically():
    solution = solve_joint([Problem(UNSTABLE, 1.0)] * 2, 0.0)
    assert solution.rates == pytest.approx([0.5, 0.5], abs=2e-3)
    values = solution.values(np.array([[0.05]]), np.array([[0.02]]))[:, 0]
    mirrored = solution.values(np.array([[0.02]]), np.array([[0.05]]))[:, 0]
    assert values[1] == pytest.approx(mirrored[2], rel=1e-6) and values[2] == pytest.approx(mirrored[1], rel=1e-6)
    assert solution.policy(np.array([0.05]), np.array([0.02])) == 1  # the larger error sends
    assert solution.policy(np.array([0.02]), np.array([0.05])) == 2


def test_a_loose_tolerance_brackets_the_reference():
    """The span's bracket holds the joint J (here the dense reference) at any iteration."""
    loose = solve_joint(loops(), 0.0, tol=2e-4)
    _, _, reference = dense(0.0, (0.0, 0.0), [8.0, 8.0])
    assert loose.J_high - loose.J_low < 2e-4
    assert loose.J_low <= reference <= loose.J_high


def test_the_bound_the_joint_optimum_and_the_schedulers_are_in_order():
    """LB <= J_joint <= every scheduler (within 3.5 se), and round robin's exact cost."""
    for losses in [(0.0, 0.0), (0.0, 0.2)]:
        problems = loops(losses)
        joint = solved(0.0, losses)
        bound = BudgetSolver(problems).solve(1.0)
        assert bound.dual < joint.J_low
        simulated = schedules(problems, {1: bound}, slots=[1], policies=SCHEDULERS, trials=60, horizon=2000,
                              seed=3)
        runs = simulate_joint(joint, problems, trials=60, horizon=2000, seed=3)
        for index, name in enumerate(SCHEDULERS):
            gap, se = paired(simulated.per_trial[0, index], runs.per_trial)
            assert gap > -3.5 * se, name  # no scheduler beats the joint law on the same noise
            assert simulated.cost[0, index] > joint.J - 3.5 * simulated.cost_se[0, index], name
        robin = simulated.cost[0, SCHEDULERS.index("round_robin")]
        assert robin == pytest.approx(round_robin_regulation(problems),
                                      abs=3.5 * simulated.cost_se[0, SCHEDULERS.index("round_robin")])
        assert runs.rates == pytest.approx(joint.rates, abs=0.01)


def test_round_robin_regulation_by_hand():
    """Two lossless loops: each waits one step in two with e = xi, so tr(W Xi) / 2 each."""
    problems = loops()
    expected = sum(float(np.trace(p.weight @ p.model.Xi)) / 2 for p in problems)
    assert round_robin_regulation(problems) == pytest.approx(expected, rel=1e-12)


@pytest.mark.slow
def test_the_joint_law_simulated_costs_J_joint():
    problems = loops((0.0, 0.2))
    joint = solved(0.0, (0.0, 0.2))
    runs = simulate_joint(joint, problems, trials=200, horizon=5000, seed=11)
    assert abs(runs.cost - joint.J) < 3 * runs.cost_se


@pytest.mark.parametrize("pair", ["scalar", "loss-on-loop-2", "example"])
def test_the_joint_memory_estimate_bounds_what_the_solve_allocates(pair):
    """The estimate the memory limit is checked against (``joint_memory`` of the final
    grid) against the peak of numpy allocations of a whole joint solve (tracemalloc),
    its coarse pilot included: the example (3 joint states) peaks at 99% of it."""
    import tracemalloc

    from workers.joint.solve import joint_memory

    problems = {"scalar": loops(), "loss-on-loop-2": loops((0.0, 0.2)),
                "example": [Problem(derive(paper_plant()), 1.0), Problem(UNSTABLE, 1.0)]}[pair]
    tracemalloc.start()
    try:
        solution = solve_joint(problems, 0.0)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    operator = solution._operator
    op = operator.op
    estimate = joint_memory(op.shape, op.out_shape, op.spacing, operator.joint.coordinates)
    assert solution.pilot_rounds >= 1
    assert peak <= estimate <= 1.6 * peak + 2**20


def test_joint_refusals_name_the_reason():
    paper = Problem(derive(paper_plant()), 1.0)
    three = Problem(derive(Plant(A=np.diag([1.1, 0.9, 0.8]), B=np.eye(3), C=np.eye(3), W=0.01 * np.eye(3),
                                 V=0.01 * np.eye(3), Q=np.eye(3), R=np.eye(3))), 1.0)
    assert "at most 4" in joint_refusal([paper, three])
    with pytest.raises(DimensionError, match="at most 4"):
        solve_joint([paper, three])
    assert "over the limit" in joint_refusal([paper, Problem(UNSTABLE, 1.0)], max_memory=10**6)
    assert joint_refusal([paper, Problem(UNSTABLE, 1.0)]) is None
    # two of the paper's plants: 4 joint states, 37^4 nodes at 0.5 sd, taken; within less memory, refused
    assert joint_refusal([paper, paper]) is None
    assert "37 x 37 x 37 x 37 = 1,874,161 points" in joint_refusal([paper, paper], max_memory=2**28)
    with pytest.raises(Exception, match="exactly two"):
        solve_joint([paper])
    with pytest.raises(Exception, match="theta"):
        solve_joint(loops(), -1.0)
    assert issubclass(JointError, Exception)


def test_the_plane_of_the_stored_law_runs_along_each_loops_most_weighted_axis():
    """A loop of two states: e_i = s_i sd_i u_i, u_i the unit eigenvector of W_i's largest
    eigenvalue (largest component positive), sd_i^2 = u_i' Xi_i u_i, the other axis at 0."""
    paper = Problem(derive(paper_plant()), 1.0)
    axis, sd = principal_axis(paper)
    W = paper.weight
    assert np.linalg.norm(axis) == pytest.approx(1.0) and axis[np.argmax(np.abs(axis))] > 0
    largest = float(axis @ W @ axis)
    assert largest == pytest.approx(np.linalg.eigvalsh(W).max(), rel=1e-12)
    np.testing.assert_allclose(W @ axis, largest * axis, atol=1e-12 * largest)
    assert sd == pytest.approx(math.sqrt(axis @ paper.model.Xi @ axis), rel=1e-12)
    # a scalar loop: its axis is 1 and its sd sd(xi)
    scalar = Problem(UNSTABLE, 1.0)
    np.testing.assert_array_equal(principal_axis(scalar)[0], [1.0])
    assert principal_axis(scalar)[1] == pytest.approx(math.sqrt(UNSTABLE.Xi[0, 0]), rel=1e-12)

    class Recorded:  # a law that records where it is asked
        def policy(self, e1, e2):
            self.e1, self.e2 = e1, e2
            return np.zeros(e1.shape[:-1], dtype=int)

    recorded, s1, s2 = Recorded(), np.array([-1.0, 0.0, 2.0]), np.array([0.5, 3.0])
    law = law_on_plane(recorded, [paper, scalar], s1, s2)
    assert law.shape == (3, 2) and law.dtype == np.int8
    np.testing.assert_allclose(recorded.e1, s1[:, None, None] * sd * axis + 0 * s2[None, :, None], rtol=1e-14)
    np.testing.assert_allclose(recorded.e2[..., 0], np.broadcast_to(s2 * math.sqrt(UNSTABLE.Xi[0, 0]), (3, 2)),
                               rtol=1e-14)


def switch_heights(law_rows, s2, sends_second):
    """Per row of the plane: the least s2 from which the row sends loop 2 to its end, or
    None when the row switches more than once (not one curve)."""
    heights = []
    for row in law_rows:
        second = sends_second(row)
        if not second.any():
            heights.append(np.inf)
            continue
        first_index = int(np.argmax(second))
        if not second[first_index:].all() or second[:first_index].any():
            return None
        heights.append(s2[first_index])
    return np.array(heights)


@pytest.mark.parametrize("pair, optimum, voi_index", [("scalar", (1.58, 1.73), (1.71, 1.80)),
                                                   ("example", (1.54, 1.94), (1.76, 2.01))])
def test_the_free_slots_law_is_one_switching_curve_below_voi_indexs(pair, optimum, voi_index):
    """The README's description (theta = 0, e1 of 0.3 to 3 sd): the law on the plane (e1, e2)
    in noise sd is one switching curve, loop 2 sending where |e2| > c(|e1|) |e1|, increasing
    (for two loops, an index rule) with c in ``optimum``; voi_index's curve has c in
    ``voi_index``, above the optimum's on every row, so voi_index sends loop 1 in the wedge
    between, where the optimum sends loop 2. ``scalar``: a = 1.2 and 0.9; ``example``:
    the paper's plant along its most-weighted axis and a = 1.2 (3 joint states)."""
    problems = loops() if pair == "scalar" else [Problem(derive(paper_plant()), 1.0), Problem(UNSTABLE, 1.0)]
    solution = solved(0.0) if pair == "scalar" else solve_joint(problems, 0.0)
    s1, s2 = np.linspace(0.3, 3.0, 28), np.linspace(0.0, 7.0, 1401)
    law = law_on_plane(solution, problems, s1, s2)
    assert set(np.unique(law)) == {1, 2}  # some loop always sends on the free slot
    joint = switch_heights(law, s2, lambda row: row == 2)
    voi = switch_heights(voi_switch_on_plane(problems, s1, s2), s2, lambda row: row < 0)
    assert joint is not None and voi is not None  # each law is one curve on each row
    assert np.all(np.diff(joint) > 0) and np.all(np.isfinite(joint))  # increasing in |e1|
    assert np.all((optimum[0] < joint / s1) & (joint / s1 < optimum[1])), joint / s1
    assert np.all((voi_index[0] < voi / s1) & (voi / s1 < voi_index[1])), voi / s1
    assert np.all(voi > 1.03 * joint)  # the wedge: c at least 3% larger on each row


@pytest.mark.slow
def test_the_examples_three_joint_states_are_in_order():
    """The paper's plant and the scalar loop (3 joint states): LB < J_joint <= each scheduler,
    its own law within 3 se of it."""
    problems = [Problem(derive(paper_plant()), 1.0), Problem(UNSTABLE, 1.0)]
    joint = solve_joint(problems, 0.0)
    assert joint.converged and joint.edge_mass < 1e-7 and sum(joint.sizes) == 3
    bound = BudgetSolver(problems).solve(1.0)
    assert bound.dual < joint.J_low
    simulated = schedules(problems, {1: bound}, slots=[1], policies=SCHEDULERS, trials=100, horizon=3000, seed=2)
    runs = simulate_joint(joint, problems, trials=100, horizon=3000, seed=2)
    for index, name in enumerate(SCHEDULERS):
        gap, se = paired(simulated.per_trial[0, index], runs.per_trial)
        assert gap > -3.5 * se, name
    assert abs(runs.cost - joint.J) < 3 * runs.cost_se


@pytest.mark.slow
def test_two_of_the_papers_plants_share_one_slot_equally_in_four_joint_states():
    paper = Problem(derive(paper_plant()), 1.0)
    joint = solve_joint([paper, paper], 0.0)
    assert joint.converged and joint.points_per_dim == (37,) * 4
    assert joint.rates == pytest.approx([0.5, 0.5], abs=1e-4) and joint.edge_mass < 1e-6
    bound = BudgetSolver([paper, paper]).solve(1.0)
    simulated = schedules([paper, paper], {1: bound}, slots=[1], policies=("voi_index",), trials=40, horizon=2000,
                          seed=4)
    assert bound.dual < joint.J_low
    assert simulated.cost[0, 0] > joint.J - 3.5 * simulated.cost_se[0, 0]


# --- two isotropic loops: the joint problem over the two radii -------------------------

ISOTROPIC_A = 0.9
TURN = np.array([[math.cos(0.5), -math.sin(0.5)], [math.sin(0.5), math.cos(0.5)]])  # U: a rotation by 0.5 rad
PLANE = derive(isotropic_plant(2, ISOTROPIC_A, TURN))  # A = 0.9 U, W = V = I: M and Xi are multiples of I
LINE = derive(isotropic_plant(1, ISOTROPIC_A))


def radial(model):
    """A loop as ``radial_joint_reference`` takes it: (n, a, weight, std)."""
    return model.n, ISOTROPIC_A, float(model.M[0, 0]), math.sqrt(float(model.Xi[0, 0]))


def radial_reference(models, reach, widths=(0.04, 0.02)):
    """The radial reference at two cell widths, and its Richardson extrapolation."""
    coarse, fine = (radial_joint_reference([radial(m) for m in models], 0.0, reach, w) for w in widths)
    return coarse, fine, richardson(coarse.J, fine.J)


def test_the_radial_reference_of_two_scalar_loops_is_the_dense_one():
    """The radial reduction checked on its own: two scalar loops (n = 1: |e| is folded
    normal) over their radii, against the dense reference over (e1, e2); both extrapolated.
    Measured: 0.3897157 and 0.3897148 from cells of 0.1 and 0.05 sd, 0.3897149 and 0.3897161
    from 0.05 and 0.025 sd (the extrapolations' own error, 3e-6 of J)."""
    unstable = derive(isotropic_plant(1, 1.1))
    models = [unstable, LINE]
    loops_radial = [(1, 1.1, float(unstable.M[0, 0]), math.sqrt(float(unstable.Xi[0, 0]))), radial(LINE)]
    radii = [radial_joint_reference(loops_radial, 0.0, (10, 10), w).J for w in (0.1, 0.05)]
    cells = [dense_joint_reference(models, 0.0, (10, 10), w).J for w in (0.1, 0.05)]
    assert richardson(*radii) == pytest.approx(richardson(*cells), rel=1e-5)


def test_a_rotating_plane_and_a_scalar_loop_match_the_radial_reference():
    """A = 0.9 U (U a rotation) beside a scalar a = 0.9 (3 joint states): the joint problem
    is rotation-invariant in the plane, so J_joint is the radial reference's over
    (|e1|, |e2|). Measured: J_joint 0.362552 at the default 0.4 sd, the reference 0.362516
    (widths 0.04 and 0.02 sd give 0.362540, 0.362522; 0.0125 sd 0.362519): 1.0e-4 of J
    (the solver's 3-D spacing; 0.2 sd gives 1.2e-5, the slow test below)."""
    solution = solve_joint([Problem(PLANE, 1.0), Problem(LINE, 1.0)], 0.0)
    coarse, fine, reference = radial_reference([PLANE, LINE], (8, 8))
    # the widths' difference (measured 5.1e-5 of J) is three times what the extrapolation removes
    assert abs(fine.J - coarse.J) < 1e-4 * reference
    assert solution.J == pytest.approx(reference, rel=2e-4)
    assert solution.J > reference  # the solver's spacing errs above (0.4, 0.32, 0.27, 0.2 sd: J falls)
    # the law is the radii's: at any angle in the plane, the reference's action on the cells
    # within 3 sd of both origins (but for the cells a tie crosses)
    r1, r2 = fine.centers
    R1, R2 = np.meshgrid(r1, r2, indexing="ij")
    near = (R1 < 3 * radial(PLANE)[3]) & (R2 < 3 * radial(LINE)[3])
    angle = np.random.default_rng(7).uniform(0, 2 * np.pi, R1.shape)
    e1 = np.stack([R1 * np.cos(angle), R1 * np.sin(angle)], axis=-1)
    e2 = np.where(angle < np.pi, R2, -R2)[..., None]
    law = solution.policy(e1, e2)
    assert np.mean(law[near] != fine.send[near]) < 0.02
    assert set(np.unique(fine.send[near])) == {1, 2}


@pytest.mark.slow
def test_the_rotating_plane_and_the_scalar_loop_refined_approach_the_radial_reference():
    """At 0.2 sd (81^3 nodes on 8 sd) J_joint is within 3e-5 of J of the reference
    (measured 1.2e-5: the solver's error falls as the spacing squared)."""
    solution = solve_joint([Problem(PLANE, 1.0), Problem(LINE, 1.0)], 0.0, half_width=8.0, points_per_dim=81)
    _, _, reference = radial_reference([PLANE, LINE], (8, 8))
    assert solution.J == pytest.approx(reference, rel=3e-5)


@pytest.mark.slow
def test_two_rotating_planes_in_four_joint_states_match_the_radial_reference():
    """Two identical loops A = 0.9 U, W = V = I (4 joint states): the 4-D joint solve
    against the radial reference over (|e1|, |e2|). Measured: J_joint 0.616159 (37^4 nodes
    at 0.5 sd), the reference 0.616057: 1.7e-4 of J; 28 s CPU."""
    solution = solve_joint([Problem(PLANE, 1.0)] * 2, 0.0)
    coarse, fine, reference = radial_reference([PLANE, PLANE], (9, 9))
    assert abs(fine.J - coarse.J) < 1.5e-4 * reference  # measured 9.3e-5 of J
    assert solution.points_per_dim == (37,) * 4
    assert solution.J == pytest.approx(reference, rel=3e-4)
    assert solution.rates == pytest.approx([0.5, 0.5], abs=1e-4)
    # the larger radius sends, at any angles, away from the tie |e1| = |e2|
    rng = np.random.default_rng(8)
    radii = rng.uniform(0, 3 * radial(PLANE)[3], (2, 400))
    clear = np.abs(radii[0] - radii[1]) > 0.3 * radial(PLANE)[3]
    angles = rng.uniform(0, 2 * np.pi, (2, 400))
    e1, e2 = (np.stack([r * np.cos(t), r * np.sin(t)], axis=-1) for r, t in zip(radii, angles))
    law = solution.policy(e1, e2)
    np.testing.assert_array_equal(law[clear], np.where(radii[0] > radii[1], 1, 2)[clear])
