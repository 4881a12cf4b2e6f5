"""The sweep file: every rule refuses with its place and reason; limits quote the estimate."""
from __future__ import annotations

import copy
import re
import json
import math
from pathlib import Path

import numpy as np
import pytest

from service.config import Limits, Settings
from workers.model import Plant
from workers.monte_carlo.laws import POLICIES
from service.sweepfile import (
    Fault,
    LimitError,
    SpecError,
    SweepSpec,
    check_limits,
    estimate,
    MAX_CURVE_POINTS,
    MAX_NESTING,
    MAX_NUMBER_LENGTH,
    load_spec,
    read_document,
)
from workers.settings import stored_points_per_dim
from bad_bodies import BAD_BODIES, SWEEP, with_raw

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "paper.json"


@pytest.fixture
def paper() -> dict:
    return json.loads(EXAMPLE.read_text())


def scalar_system(label: str = "scalar", **overrides) -> dict:
    system = dict(label=label, A=0.9, B=1, C=1, W=0.01, V=0.01, Q=1, R=1)
    system.update(overrides)
    return system


def faults_of(document) -> list[Fault]:
    with pytest.raises(SpecError) as raised:
        load_spec(document)
    return raised.value.faults


def assert_only_fault(document, location: str, reason: str) -> None:
    faults = faults_of(document)
    assert [fault.location for fault in faults] == [location], faults
    assert reason in faults[0].reason, faults[0]


# --- what is accepted ------------------------------------------------------------------


def test_paper_example_is_the_spec_document(paper):
    spec = load_spec(EXAMPLE)
    assert spec.labels == ["paper"]
    np.testing.assert_allclose(spec.thetas, np.linspace(0.1, 5, 50))
    assert spec.sizes == [(2, 1, 2)]
    assert spec.delay == "one-step"
    assert spec.monte_carlo.policies == list(POLICIES)
    assert (spec.monte_carlo.trials, spec.monte_carlo.horizon) == (2000, 1000)
    assert spec.closed_loop is not None and spec.closed_loop.trials == 200
    np.testing.assert_array_equal(spec.plants()[0].A, [[1.3, 0], [0, -1.1]])


def test_path_dict_json_text_and_bytes_give_the_same_spec(paper):
    text = EXAMPLE.read_text()
    specs = [load_spec(EXAMPLE), load_spec(str(EXAMPLE)), load_spec(paper),
             load_spec(text), load_spec(text.encode())]
    assert all(spec == specs[0] for spec in specs)


def test_scalars_are_accepted_for_1x1_matrices(paper):
    spec = load_spec(dict(paper, systems=[scalar_system()]))
    plant = spec.plants()[0]
    assert isinstance(plant, Plant)
    assert plant.A.shape == (1, 1) and plant.A[0, 0] == 0.9


def test_log_spacing_hits_both_ends(paper):
    spec = load_spec(dict(paper, theta={"start": 0.1, "stop": 10, "num": 3, "spacing": "log"}))
    np.testing.assert_allclose(spec.thetas, [0.1, 1, 10])


def test_theta_list_is_kept_as_given(paper):
    spec = load_spec(dict(paper, theta=[0.2, 0.5, 3]))
    np.testing.assert_array_equal(spec.thetas, [0.2, 0.5, 3])


def test_omitted_sections_take_the_documented_defaults(paper):
    document = {"systems": paper["systems"], "theta": [1.0]}
    spec = load_spec(document)
    assert spec.delay == "one-step"
    assert spec.closed_loop is None
    assert spec.value_iteration.points_per_dim is None
    assert spec.value_iteration.tol == 1e-9 and spec.value_iteration.max_iter == 10_000
    assert spec.monte_carlo.policies == list(POLICIES)
    assert (spec.monte_carlo.trials, spec.monte_carlo.horizon, spec.monte_carlo.seed) == (
        2000, 1000, 0)


def test_resolved_records_the_chosen_defaults(paper):
    resolved = load_spec({"systems": paper["systems"], "theta": [0.5, 1.0]}).resolved()
    assert resolved["name"] == "sweep"
    assert resolved["theta"] == [0.5, 1.0]
    assert resolved["labels"] == ["paper"]
    assert resolved["monte_carlo"]["trials"] == 2000
    assert resolved["stored_points_per_dim"] == [stored_points_per_dim(2, None)] == [101]
    json.dumps(resolved)  # recorded as a dataset attribute, so it must be JSON


def test_the_cost_estimator_is_renewal_unless_the_paper_protocol_is_asked_for(paper):
    assert load_spec(paper).resolved()["monte_carlo"]["estimator"] == "renewal"
    paper["monte_carlo"]["estimator"] = "runs_from_zero"
    assert load_spec(paper).resolved()["monte_carlo"]["estimator"] == "runs_from_zero"
    paper["monte_carlo"]["estimator"] = "from zero"
    assert_only_fault(paper, "monte_carlo.estimator", "'renewal' or 'runs_from_zero'")


def test_stored_grid_is_fit_for_plots_even_when_the_solver_grid_is_coarser(paper):
    paper["value_iteration"]["points_per_dim"] = 41
    assert load_spec(paper).resolved()["stored_points_per_dim"] == [101]


def test_a_solver_grid_finer_than_the_plot_grid_is_stored_as_it_is(paper):
    paper["value_iteration"]["points_per_dim"] = 151
    assert load_spec(paper).resolved()["stored_points_per_dim"] == [151]


def test_stored_grid_is_configurable_and_recorded(paper):
    paper["value_iteration"].update(points_per_dim=41, stored_points_per_dim=61)
    spec = load_spec(paper)
    assert spec.resolved()["stored_points_per_dim"] == [61]
    assert spec.resolved()["value_iteration"]["stored_points_per_dim"] == 61
    assert estimate(spec)["stored_points_per_cell"] == 61**2


@pytest.mark.parametrize("value", [4, 100, 3, 0])
def test_a_stored_grid_that_is_not_odd_and_at_least_5_is_refused_at_its_place(paper, value):
    paper["value_iteration"]["stored_points_per_dim"] = value
    assert_only_fault(paper, "value_iteration.stored_points_per_dim",
                      f"must be an odd integer >= 5 (so that e = 0 is a node), got {value}")


def test_too_fine_a_stored_grid_is_refused_with_the_point_count(paper):
    paper["value_iteration"]["stored_points_per_dim"] = 401
    with pytest.raises(LimitError) as raised:
        check_limits(load_spec(paper), Limits(max_grid_points=100_000))
    (fault,) = raised.value.faults
    assert fault.location == "value_iteration.stored_points_per_dim"
    assert "401**2 = 160801 stored grid points per cell" in fault.reason


def test_automatic_stored_grid_is_odd_and_within_the_2d_plot_budget():
    assert stored_points_per_dim(1, None) == stored_points_per_dim(2, None) == 101
    assert stored_points_per_dim(3, None) == 21  # 21**3 = 9261 <= 101**2 < 23**3
    for n in range(1, 7):
        count = stored_points_per_dim(n, None)
        assert count % 2 == 1
        assert count >= 5
        assert count**n <= 101**2 or count == 5


# --- one refusal per rule ----------------------------------------------------------------


def test_not_symmetric_W_is_refused_at_its_place(paper):
    second = copy.deepcopy(paper["systems"][0])
    second["label"] = "second"
    second["W"] = [[0.001, 0.0005], [0, 0.001]]
    assert_only_fault(dict(paper, systems=[paper["systems"][0], second]),
                      "systems[1].W", "not symmetric")


def test_negative_V_is_refused(paper):
    paper["systems"][0]["V"] = [[0.001, 0], [0, -0.001]]
    assert_only_fault(paper, "systems[0].V", "not positive semidefinite")


def test_singular_R_is_refused(paper):
    paper["systems"][0]["R"] = [[0]]
    assert_only_fault(paper, "systems[0].R", "not positive definite")


def test_B_with_wrong_rows_is_refused(paper):
    paper["systems"][0]["B"] = [[0.1], [0.1], [0.1]]
    assert_only_fault(paper, "systems[0].B", "expected 2 rows")


def test_non_finite_entry_is_refused(paper):
    paper["systems"][0]["A"] = [[math.inf, 0], [0, -1.1]]
    assert_only_fault(paper, "systems[0].A", "NaN or infinite")


def test_unstabilizable_pair_is_refused(paper):
    paper["systems"][0]["B"] = [[0.1], [0]]
    assert_only_fault(paper, "systems[0].B", "not stabilizable")


def test_undetectable_pair_is_refused(paper):
    paper["systems"][0]["C"] = [[1, 0]]
    paper["systems"][0]["V"] = [[0.001]]
    assert_only_fault(paper, "systems[0].C", "(A, C) is not detectable")


def test_unpenalized_unstable_mode_is_refused(paper):
    paper["systems"][0]["Q"] = [[1, 0], [0, 0]]
    assert_only_fault(paper, "systems[0].Q", "(A, Q^1/2) is not detectable")


def test_ragged_matrix_is_refused(paper):
    paper["systems"][0]["A"] = [[1.3, 0], [0]]
    assert_only_fault(paper, "systems[0].A", "not a matrix")


def test_expressions_and_I_work_in_a_system_without_parameters_as_in_a_template(paper):
    written = load_spec(paper).plants()[0]
    paper["systems"][0].update(A=[[1.3, "0"], [0, "-11 / 10"]], C="I", W="0.001 * I", Q="I")
    plant = load_spec(paper).plants()[0]
    for name in ("A", "B", "C", "W", "V", "Q", "R"):
        np.testing.assert_array_equal(getattr(plant, name), getattr(written, name), err_msg=name)
    assert load_spec(paper).parameter_names == [] and load_spec(paper).labels == ["paper"]


def test_a_text_entry_that_is_no_expression_is_refused_at_its_matrix(paper):
    paper["systems"][0]["A"] = [[1.3, "zero"], [0, -1.1]]
    assert_only_fault(paper, "systems[0].A[0][1]", "unknown name 'zero' (a system without parameters knows only I)")


def test_flat_list_is_refused_with_how_to_write_a_column(paper):
    paper["systems"][0]["B"] = [0.1, 0.1]
    assert_only_fault(paper, "systems[0].B", "write a column as [[0.1], [0.1]]")


def test_missing_matrix_is_refused(paper):
    del paper["systems"][0]["R"]
    assert_only_fault(paper, "systems[0].R", "Field required")


def test_duplicate_label_is_refused_at_the_second_use(paper):
    assert_only_fault(dict(paper, systems=paper["systems"] * 2),
                      "systems[1].label", "duplicate label 'paper' (already used by systems[0])")


def test_systems_of_different_sizes_share_a_sweep_each_with_its_own_stored_grid(paper):
    three = {"label": "three", "A": [[1.1, 0, 0], [0, 0.5, 0], [0, 0, 0.2]], "B": [[1], [1], [1]],
             "C": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "W": [[0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]],
             "V": [[0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]], "Q": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "R": 1}
    spec = load_spec(dict(paper, systems=[scalar_system(), paper["systems"][0], three]))
    assert spec.sizes == [(1, 1, 1), (2, 1, 2), (3, 1, 3)]
    settings = spec.settings()
    assert [settings.stored_points(s) for s in range(3)] == [101, 101, 21]
    # each axis as long as the longest of the systems that have it
    assert settings.grid_points == (101, 101, 21)
    resolved = spec.resolved()
    assert (resolved["n"], resolved["m"], resolved["p"]) == ([1, 2, 3], [1, 1, 1], [1, 2, 3])
    assert resolved["stored_points_per_dim"] == [101, 101, 21]
    assert estimate(spec)["stored_points_per_cell"] == 101 * 101 * 21



def test_no_systems_is_refused(paper):
    assert_only_fault(dict(paper, systems=[]), "systems", "at least 1 item")


def test_non_positive_theta_is_refused(paper):
    assert_only_fault(dict(paper, theta=[0.5, 0.0, 1.0]), "theta[1]", "must be finite and > 0")


def test_non_finite_theta_is_refused(paper):
    assert_only_fault(dict(paper, theta=[0.5, math.inf]), "theta[1]", "must be finite and > 0")


def test_unordered_theta_list_is_refused(paper):
    assert_only_fault(dict(paper, theta=[0.5, 2.0, 1.0]), "theta[2]", "strictly increasing")


def test_empty_theta_list_is_refused(paper):
    assert_only_fault(dict(paper, theta=[]), "theta", "at least 1 item")


def test_non_positive_theta_start_is_refused(paper):
    paper["theta"]["start"] = -0.1
    assert_only_fault(paper, "theta.start", "must be finite and > 0")


def test_theta_stop_below_start_is_refused(paper):
    paper["theta"]["stop"] = 0.05
    assert_only_fault(paper, "theta.stop", "must be >= start")


def test_repeating_theta_range_is_refused(paper):
    paper["theta"].update(start=1.0, stop=1.0, num=3)
    assert_only_fault(paper, "theta.num", "must be 1 when start == stop")


def test_theta_range_without_values_is_refused(paper):
    paper["theta"]["num"] = 0
    assert_only_fault(paper, "theta.num", "greater than or equal to 1")


def test_unknown_spacing_is_refused(paper):
    paper["theta"]["spacing"] = "geometric"
    assert_only_fault(paper, "theta.spacing", "'linear' or 'log'")


def test_unknown_delay_is_refused(paper):
    assert_only_fault(dict(paper, delay="two-step"), "delay", "'one-step' or 'none'")


def test_unknown_policy_is_refused(paper):
    paper["monte_carlo"]["policies"] = ["voi", "optimal"]
    assert_only_fault(paper, "monte_carlo.policies[1]", "Input should be 'voi'")


def test_duplicate_policy_is_refused(paper):
    paper["monte_carlo"]["policies"] = ["voi", "greedy", "voi"]
    assert_only_fault(paper, "monte_carlo.policies[2]", "duplicate policy 'voi'")


def test_no_policies_is_refused(paper):
    paper["monte_carlo"]["policies"] = []
    assert_only_fault(paper, "monte_carlo.policies", "at least 1 item")


def test_zero_trials_is_refused(paper):
    paper["monte_carlo"]["trials"] = 0
    assert_only_fault(paper, "monte_carlo.trials", "greater than or equal to 1")


def test_more_curve_points_than_the_bound_are_refused(paper):
    paper["monte_carlo"]["parameters"] = MAX_CURVE_POINTS
    load_spec(paper)
    paper["monte_carlo"]["parameters"] = 10**12  # the store's k coordinate alone: 8 TB
    assert_only_fault(paper, "monte_carlo.parameters", f"less than or equal to {MAX_CURVE_POINTS}")


def test_negative_seed_is_refused(paper):
    paper["monte_carlo"]["seed"] = -1
    assert_only_fault(paper, "monte_carlo.seed", "greater than or equal to 0")


def test_grid_too_coarse_is_refused(paper):
    paper["value_iteration"]["points_per_dim"] = 3
    assert_only_fault(paper, "value_iteration.points_per_dim", "odd integer >= 5")


def test_even_grid_is_refused_because_zero_must_be_a_node(paper):
    paper["value_iteration"]["points_per_dim"] = 40
    assert_only_fault(paper, "value_iteration.points_per_dim", "odd integer >= 5")


def test_non_positive_tolerance_is_refused(paper):
    paper["value_iteration"]["tol"] = 0
    assert_only_fault(paper, "value_iteration.tol", "must be finite and > 0")


def test_non_positive_half_width_is_refused(paper):
    paper["value_iteration"]["half_width"] = -0.2
    assert_only_fault(paper, "value_iteration.half_width", "must be finite and > 0")


def test_zero_closed_loop_horizon_is_refused(paper):
    paper["closed_loop"]["horizon"] = 0
    assert_only_fault(paper, "closed_loop.horizon", "greater than or equal to 1")


def test_misspelled_key_is_refused(paper):
    paper["montecarlo"] = paper.pop("monte_carlo")
    assert_only_fault(paper, "montecarlo", "Extra inputs are not permitted")


def test_invalid_json_text_is_refused():
    faults = faults_of('{"systems": [}')
    assert len(faults) == 1 and "not valid JSON" in faults[0].reason


@pytest.mark.parametrize("bad", BAD_BODIES, ids=[bad.name for bad in BAD_BODIES])
def test_a_body_beyond_the_parsers_bounds_is_refused_at_its_place(bad):
    with pytest.raises(SpecError) as raised:
        read_document(bad.body)
    faults = [(fault.location or "body", fault.reason) for fault in raised.value.faults]
    assert {field for field, _ in faults} == {bad.field}, faults
    assert bad.words in faults[0][1], faults


@pytest.mark.parametrize("bad", BAD_BODIES, ids=[bad.name for bad in BAD_BODIES])
def test_a_file_beyond_the_parsers_bounds_is_refused_as_its_bytes_are(bad, tmp_path):
    path = tmp_path / "sweep.json"
    path.write_bytes(bad.body)
    assert [(f.location or "body", f.reason) for f in faults_of(path)] == \
        [(f.location or "body", f.reason) for f in faults_of(bad.body)]


def test_the_bounds_themselves_are_read():
    assert read_document(with_raw(("name",), b"[" * (MAX_NESTING - 1) + b"]" * (MAX_NESTING - 1)))
    seed = read_document(with_raw(("monte_carlo", "seed"), b"7" * MAX_NUMBER_LENGTH))
    assert seed["monte_carlo"]["seed"] == int("7" * MAX_NUMBER_LENGTH)
    assert read_document(with_raw(("theta", 0), b"1.7e308"))["theta"][0] == 1.7e308
    # a surrogate pair written as escapes is one character, and brackets in a string do not nest
    named = read_document(with_raw(("name",), b'"\\ud83d\\ude00 ' + b"[" * 100 + b'"'))
    assert named["name"] == "\U0001f600 " + "[" * 100


def test_a_sweep_file_in_utf8_with_any_character_is_read():
    named = load_spec(json.dumps({**SWEEP, "name": "café θ ✓"}, ensure_ascii=False).encode())
    assert named.name == "café θ ✓"


def test_missing_file_is_refused(tmp_path):
    faults = faults_of(tmp_path / "absent.json")
    assert len(faults) == 1 and "cannot read" in faults[0].reason


def test_every_fault_is_reported_at_once(paper):
    bad_W = copy.deepcopy(paper["systems"][0])
    bad_W["W"] = [[0.001, 0.0005], [0, 0.001]]
    document = dict(paper, systems=[paper["systems"][0], bad_W], theta=[1.0, -1.0],
                    delay="later")
    faults = faults_of(document)
    assert {str(fault) for fault in faults} >= {
        "systems[1].W: not symmetric",
        "systems[1].label: duplicate label 'paper' (already used by systems[0])",
        "theta[1]: must be finite and > 0, got -1.0",
    }
    assert "delay" in {fault.location for fault in faults}
    assert len(faults) == 4


def test_spec_error_message_has_one_line_per_fault(paper):
    paper["delay"] = "later"
    paper["theta"] = [-1.0]
    with pytest.raises(SpecError) as raised:
        load_spec(paper)
    lines = str(raised.value).splitlines()
    assert len(lines) == 2 and lines[0].startswith("theta[0]: ")


def test_constructing_the_model_directly_applies_the_same_rules(paper):
    paper["systems"] = paper["systems"] * 2
    with pytest.raises(ValueError, match=r"systems\[1\]\.label: duplicate label"):
        SweepSpec.model_validate(paper)


# --- limits ------------------------------------------------------------------------------


def test_estimate_counts_monte_carlo_and_closed_loop_steps(paper):
    figures = estimate(load_spec(paper))
    assert figures["cells"] == 50
    assert figures["steps"] == 50 * 6 * 2000 * 1000 + 50 * 6 * 200 * 2000
    assert figures["grid_points_per_cell"] is None


def test_paper_example_is_within_the_default_limits(paper):
    assert check_limits(load_spec(paper), Limits())["cells"] == 50


def test_too_many_systems_are_refused_with_the_count(paper):
    spec = load_spec(dict(paper, systems=[scalar_system(f"s{i}") for i in range(3)]))
    with pytest.raises(LimitError) as raised:
        check_limits(spec, Limits(max_systems=2))
    assert raised.value.faults == [
        Fault("systems", "3 systems exceed the limit of 2 (VOI_SWEEP_MAX_SYSTEMS)")]
    assert raised.value.estimate["systems"] == 3


def test_too_many_thetas_are_refused_with_the_count(paper):
    with pytest.raises(LimitError) as raised:
        check_limits(load_spec(paper), Limits(max_thetas=10))
    assert raised.value.faults == [
        Fault("theta", "50 theta values exceed the limit of 10 (VOI_SWEEP_MAX_THETAS)")]


def test_too_fine_a_grid_is_refused_with_the_point_count(paper):
    paper["value_iteration"]["points_per_dim"] = 301
    with pytest.raises(LimitError) as raised:
        check_limits(load_spec(paper), Limits(max_grid_points=50_000))
    (fault,) = raised.value.faults
    assert fault.location == "value_iteration.points_per_dim"
    assert "301**2 = 90601 grid points per cell" in fault.reason
    assert raised.value.estimate["grid_points_per_cell"] == 90_601



def test_the_grid_estimate_counts_the_dimensions_a_system_is_solved_in():
    """A third state, stable, noiseless and unmeasured: e moves in the first two, where
    ``solve`` puts its grid of points_per_dim**2 nodes, not **3."""
    system = dict(label="reduced", A=[[0.9, 0.2, 0], [0, 0.8, 0], [0, 0, 0.5]], B=np.eye(3).tolist(),
                  C=np.eye(3)[:2].tolist(), W=np.diag([1.0, 1.0, 0.0]).tolist(), V=np.eye(2).tolist(),
                  Q=np.eye(3).tolist(), R=np.eye(3).tolist())
    spec = load_spec({"name": "reduced", "systems": [system], "theta": [1.0],
                      "value_iteration": {"points_per_dim": 101}})
    assert spec.sizes == [(3, 3, 2)]
    assert estimate(spec)["grid_points_per_cell"] == 101**2
    with pytest.raises(LimitError) as raised:
        check_limits(spec, Limits(max_grid_points=10_000))
    (fault,) = raised.value.faults
    assert "101**2 = 10201 grid points per cell" in fault.reason

def test_too_much_simulation_is_refused_with_the_step_estimate(paper):
    with pytest.raises(LimitError) as raised:
        check_limits(load_spec(paper), Limits(max_steps=10**8))
    (fault,) = raised.value.faults
    assert fault.location == "monte_carlo"
    assert "7.2e+08 simulated steps" in fault.reason
    assert raised.value.estimate["steps"] == 720_000_000


def test_oversized_body_is_refused_before_parsing():
    with pytest.raises(LimitError) as raised:
        load_spec("{" + " " * 200 + "}", limits=Limits(max_body_bytes=100))
    assert "202 bytes, over the limit of 100 (VOI_SWEEP_MAX_BODY_BYTES)" in str(raised.value)


def test_load_spec_applies_limits_when_given(paper):
    with pytest.raises(LimitError):
        load_spec(paper, limits=Limits(max_thetas=1))


def test_limits_come_from_the_environment(monkeypatch):
    monkeypatch.setenv("VOI_SWEEP_MAX_SYSTEMS", "7")
    monkeypatch.setenv("VOI_SWEEP_MAX_STEPS", "1000")
    limits = Settings().limits
    assert (limits.max_systems, limits.max_steps) == (7, 1000)
    assert limits.max_thetas == Limits.model_fields["max_thetas"].default


# --- templates: the expression grammar ----------------------------------------------------

from hypothesis import given, settings as hypothesis_settings, strategies as st  # noqa: E402

from service.sweepfile import EXPANSION_CEILING, RESERVED_NAMES  # noqa: E402
from workers.templates import MAX_DEPTH, ExpressionError, Identity, parse  # noqa: E402


@pytest.mark.parametrize("text, expected", [
    ("a + b", 1.5 + -0.25),
    ("a - b", 1.5 - -0.25),
    ("a * b", 1.5 * -0.25),
    ("a / b", 1.5 / -0.25),
    ("a ** 2", 2.25),
    ("b ** -1", -4.0),
    ("-a", -1.5),
    ("--a", 1.5),
    ("-a ** 2", -2.25),             # ** binds tighter than the unary minus on its left
    ("2 ** 3 ** 2", 512.0),          # and is right-associative
    ("(a + b) * 2", 2.5),
    ("a + b * 2", 1.0),
    ("1e-3 * a", 0.0015),
    (".5 + 2.", 2.5),
    ("7", 7.0),
])
def test_each_operator_computes_what_arithmetic_says(text, expected):
    assert parse(text).evaluate({"a": 1.5, "b": -0.25}) == expected


@pytest.mark.parametrize("text, coefficient", [
    ("I", 1.0), ("w * I", 0.5), ("I * w", 0.5), ("I / 4", 0.25), ("-I", -1.0),
    ("2 * I - I", 1.0), ("(w * I) * (4 * I)", 2.0), ("(2 * I) ** 3", 8.0), ("I + I", 2.0),
])
def test_the_identity_is_a_multiple_of_I(text, coefficient):
    expression = parse(text)
    assert expression.is_matrix
    assert expression.evaluate({"w": 0.5}) == Identity(coefficient)


def _render(tree) -> str:
    if isinstance(tree, str):
        return tree
    op, left, right = tree
    return f"({_render(left)} {op} {_render(right)})" if op != "neg" else f"(-{_render(left)})"


_leaves = st.sampled_from(["a", "b", "2", "0.5", "3e-1", "1.25"])
_trees = st.recursive(
    _leaves,
    lambda children: st.tuples(st.sampled_from(["+", "-", "*", "/", "**", "neg"]), children, children),
    max_leaves=12,
)


@hypothesis_settings(max_examples=300, deadline=None)
@given(_trees, st.floats(0.1, 3), st.floats(-3, 3))
def test_any_expression_agrees_with_python_arithmetic(tree, a, b):
    # Python's own evaluator is the independent reference here, in the test only
    text = _render(tree)
    try:
        expected = eval(text, {"__builtins__": {}}, {"a": a, "b": b})  # noqa: S307
    except (ZeroDivisionError, OverflowError):
        with pytest.raises(ExpressionError):
            parse(text).evaluate({"a": a, "b": b})
        return
    if isinstance(expected, complex) or not math.isfinite(expected):
        with pytest.raises(ExpressionError):
            parse(text).evaluate({"a": a, "b": b})
        return
    assert parse(text).evaluate({"a": a, "b": b}) == pytest.approx(expected, rel=1e-12, abs=1e-300)


@pytest.mark.parametrize("text, reason", [
    ("a.real", "attribute access is not allowed"),
    ("().__class__", "attribute access is not allowed"),
    ("a.__class__.__bases__", "attribute access is not allowed"),
    ("abs(a)", "calls are not allowed"),
    ("__import__('os')", "dunder names are not allowed"),
    ("__builtins__", "dunder names are not allowed"),
    ("(a)(2)", "calls are not allowed"),
    ("a[0]", "indexing is not allowed"),
    ("'a'", "strings are not allowed"),
    ("lambda: 1", ": is not allowed"),
    ("a if a else b", "unexpected 'if'"),
    ("a, b", "commas are not allowed"),
    ("a @ I", "@ is not allowed"),
    ("a ^ 2", "write ** for powers"),
    ("a == 1", "assignment and comparison are not allowed"),
    ("a + I", "+ between a number and a matrix"),
    ("1 / I", "division by a matrix"),
    ("2 ** I", "a matrix exponent"),
    ("+a", "unexpected '+'"),
    ("", "empty expression"),
    ("a b", "unexpected 'b'"),
    ("(a + 1", "is never closed"),
    ("a +", "the expression ends"),
    ("a" + " + a" * 300, "longer than 500 characters"),
    ("(" * (MAX_DEPTH + 1) + "a" + ")" * (MAX_DEPTH + 1), f"nested more than {MAX_DEPTH} deep"),
    ("-" * (MAX_DEPTH + 1) + "a", f"nested more than {MAX_DEPTH} deep"),
])
def test_anything_outside_the_grammar_is_refused_with_its_reason(text, reason):
    with pytest.raises(ExpressionError, match=re.escape(reason)):
        parse(text)


@pytest.mark.parametrize("text, values, reason", [
    ("1 / (a - 1)", {"a": 1.0}, "division by zero"),
    ("10 ** a", {"a": 400.0}, "overflows"),
    ("a ** 0.5", {"a": -4.0}, "complex"),
    ("a * 1e300 * 1e300", {"a": 1.0}, "not finite"),
    ("(0 * I) ** -1", {}, "division by zero"),
    ("I ** 0.5", {}, "non-integer power"),
])
def test_values_an_expression_cannot_take_are_refused(text, values, reason):
    with pytest.raises(ExpressionError, match=reason):
        parse(text).evaluate(values)


# --- templates in the sweep file ----------------------------------------------------------


def pole_template(**overrides) -> dict:
    """The docs/sweep-file.md template: the paper's plant with its unstable pole a and noise w swept."""
    template = {"label": "pole", "A": [["a", 0], [0, -1.1]], "B": [[0.1], [0.1]], "C": "I",
                "W": "w * I", "V": "0.001 * I", "Q": "I", "R": [[1]],
                "parameters": {"a": {"start": 1.0, "stop": 1.5, "num": 11}, "w": [1e-4, 1e-3]}}
    template.update(overrides)
    return template


def with_systems(paper, *systems) -> dict:
    return dict(paper, systems=list(systems))


def test_a_template_expands_to_its_product_grid_with_readable_labels(paper):
    spec = load_spec(with_systems(paper, paper["systems"][0], pole_template()))
    assert len(spec.systems) == 1 + 11 * 2
    assert spec.labels[:4] == ["paper", "pole[a=1,w=0.0001]", "pole[a=1,w=0.001]", "pole[a=1.05,w=0.0001]"]
    assert "pole[a=1.3,w=0.001]" in spec.labels
    assert spec.parameter_names == ["a", "w"]
    values = spec.parameter_values()
    assert math.isnan(values["a"][0]) and math.isnan(values["w"][0])  # the hand-written one
    # 1.0 + 6 * 0.05 is 1.3 exactly, as written, so that sel(a=1.3) finds it
    assert 1.3 in values["a"].tolist() and 1.15 in values["a"].tolist()
    assert spec.entries[1].count == 22


def test_an_expanded_system_equals_the_same_system_written_by_hand(paper):
    spec = load_spec(with_systems(paper, pole_template()))
    system = spec.systems[spec.labels.index("pole[a=1.3,w=0.001]")]
    by_hand = load_spec(paper).plants()[0]  # the paper's plant is a = 1.3, w = 0.001
    for name in ("A", "B", "C", "W", "V", "Q", "R"):
        np.testing.assert_array_equal(getattr(system.plant, name), getattr(by_hand, name), err_msg=name)
    assert system.parameters == {"a": 1.3, "w": 0.001}


def test_a_scalar_template_needs_no_rows(paper):
    template = {"label": "scalar", "A": "a", "B": 1, "C": 1, "W": "w", "V": 0.01, "Q": 1, "R": "r",
                "parameters": {"a": [1.1, 1.2], "w": [0.01], "r": {"start": 0.5, "stop": 2, "num": 3,
                                                                   "spacing": "log"}}}
    spec = load_spec(with_systems(paper, template))
    assert spec.sizes == [(1, 1, 1)] * 6
    assert spec.labels[0] == "scalar[a=1.1,w=0.01,r=0.5]"
    assert spec.systems[1].plant.R[0, 0] == 1.0  # geomspace(0.5, 2, 3)[1], kept to 12 digits


def test_the_sweep_file_as_written_comes_back_from_the_spec(paper):
    document = with_systems(paper, paper["systems"][0], pole_template())
    spec = load_spec(document)
    dumped = spec.model_dump(mode="json")
    assert dumped["systems"][1]["A"] == [["a", 0.0], [0.0, -1.1]]
    assert dumped["systems"][1]["W"] == "w * I"
    assert load_spec(dumped) == spec and load_spec(dumped).labels == spec.labels
    assert spec.resolved()["parameters"] == ["a", "w"]
    assert len(spec.resolved()["labels"]) == 23


def test_hand_written_systems_and_templates_of_different_sizes_mix(paper):
    scalar = {"label": "scalar", "A": "a", "B": 1, "C": 1, "W": 0.01, "V": 0.01, "Q": 1, "R": 1,
              "parameters": {"a": [1.1, 1.2]}}
    spec = load_spec(with_systems(paper, paper["systems"][0], scalar))
    assert spec.sizes == [(2, 1, 2), (1, 1, 1), (1, 1, 1)]


def test_an_unknown_name_is_refused_at_its_entry(paper):
    assert_only_fault(with_systems(paper, pole_template(A=[["a", "b"], [0, -1.1]])),
                      "systems[0].A[0][1]", "unknown name 'b' (parameters: a, w)")


def test_an_expression_outside_the_grammar_is_refused_at_its_matrix(paper):
    assert_only_fault(with_systems(paper, pole_template(W="w.__class__")),
                      "systems[0].W", "attribute access is not allowed")
    assert_only_fault(with_systems(paper, pole_template(W="exp(w) * I")),
                      "systems[0].W", "calls are not allowed")


def test_a_bad_shape_names_the_template_its_values_and_the_matrix(paper):
    faults = faults_of(with_systems(paper, pole_template(B=[["a"], [0.1], [0.1]])))
    assert [fault.location for fault in faults] == ["systems[0].B"]
    assert faults[0].reason.startswith("template 'pole' at a=1, w=0.0001: shape (3, 1)")
    assert "(and at 21 more of its 22 parameter points)" in faults[0].reason


def test_a_value_that_makes_the_plant_unstabilizable_is_refused_with_that_value(paper):
    # B's first entry b: at b = 0 the unstable mode 1.3 gets no input
    template = pole_template(A=[[1.3, 0], [0, -1.1]], B=[["b"], [0.1]],
                             parameters={"b": [0.1, 0, 0.2], "w": [1e-3]})
    assert_only_fault(with_systems(paper, template), "systems[0].B",
                      "template 'pole' at b=0, w=0.001: (A, B) is not stabilizable: mode 1.3 is uncontrollable")


def test_a_value_an_expression_cannot_take_is_refused_with_that_value(paper):
    template = pole_template(A=[["1 / (a - 1.2)", 0], [0, -1.1]])
    assert_only_fault(with_systems(paper, template), "systems[0].A[0][0]",
                      "template 'pole' at a=1.2, w=0.0001: division by zero (and at 1 more")


@pytest.mark.parametrize("override, location, reason", [
    ({"B": "I"}, "systems[0].B", "I needs a square matrix here, but B must be 2 x 1"),
    ({"A": [["a * I", 0], [0, 1]]}, "systems[0].A[0][0]", "an entry must be a number, not a matrix"),
    ({"A": "a * I", "B": "I", "C": "I", "R": "I"}, "systems[0].A", "the size of I cannot be inferred"),
    ({"A": [["a", 0], [0, True]]}, "systems[0].A[1][1]", "must be a number or an expression"),
    ({"W": [0.1, 0.1]}, "systems[0].W", "must be a list of rows"),
    ({"parameters": {"a": [1.1], "w": [1e-3], "q": [1]}}, "systems[0].parameters.q", "not used by any matrix"),
    ({"parameters": {"a": [1.1, 1.2, 1.1], "w": [1e-3]}}, "systems[0].parameters.a[2]", "repeats [0]"),
    ({"parameters": {"a": [1.1, float("inf")], "w": [1e-3]}}, "systems[0].parameters.a[1]", "must be finite"),
    ({"parameters": {"a": [], "w": [1e-3]}}, "systems[0].parameters.a", "at least 1 item"),
    ({"parameters": {"a": {"start": 1.5, "stop": 1, "num": 3}, "w": [1e-3]}},
     "systems[0].parameters.a.stop", "must be >= start"),
    ({"parameters": {"a": {"start": -1, "stop": 1, "num": 3, "spacing": "log"}, "w": [1e-3]}},
     "systems[0].parameters.a.start", "must be > 0 with log spacing"),
    ({"parameters": {"a": {"start": 1, "stop": 2, "num": 2 * 10**6}, "w": [1e-3]}},
     "systems[0].parameters.a.num", "less than or equal to 1000000"),
])
def test_each_template_fault_is_refused_at_its_place(paper, override, location, reason):
    assert_only_fault(with_systems(paper, pole_template(**override)), location, reason)


@pytest.mark.parametrize("name", ["theta", "system", "I", "J_opt", "g0", "grid_e1", "policy", "done", "format",
                                  "n_states", "n_inputs", "n_outputs"])
def test_a_parameter_may_not_take_a_name_of_the_dataset(paper, name):
    template = pole_template(A=[[name, 0], [0, -1.1]], parameters={name: [1.1], "w": [1e-3]})
    faults = faults_of(with_systems(paper, template))
    assert Fault(f"systems[0].parameters.{name}", faults[0].reason) in faults
    assert "reserved" in faults[0].reason


def test_dunder_and_odd_parameter_names_are_refused(paper):
    for name, reason in (("__class__", "dunder"), ("_a", "underscore"), ("a-b", "must be a name")):
        template = pole_template(parameters={name: [1.1], "a": [1.2], "w": [1e-3]})
        faults = faults_of(with_systems(paper, template))
        assert any(f.location == f"systems[0].parameters.{name}" and reason in f.reason for f in faults), faults


def test_an_expanded_label_that_repeats_a_hand_written_one_is_refused(paper):
    paper_system = dict(paper["systems"][0], label="pole[a=1.3,w=0.001]")
    faults = faults_of(with_systems(paper, paper_system, pole_template()))
    assert [str(f) for f in faults] == [
        "systems[1].label: duplicate label 'pole[a=1.3,w=0.001]' (from the template at systems[1]) "
        "(already used by systems[0])"]


def test_every_reserved_name_is_a_name_of_the_dataset():
    from service.coordinator import template_for
    
    dataset = template_for(load_spec(EXAMPLE), load_spec(EXAMPLE).settings())
    names = set(dataset.variables) | set(dataset.dims)
    grid = {name for name in names if re.fullmatch(r"g\d+|grid_e\d+", name)}
    assert names - grid <= RESERVED_NAMES


# --- templates and the limits -------------------------------------------------------------

def test_the_limits_count_expanded_systems_and_cells(paper):
    spec = load_spec(with_systems(paper, pole_template()))
    figures = estimate(spec)
    assert (figures["systems"], figures["cells"]) == (22, 22 * 50)
    with pytest.raises(LimitError) as raised:
        check_limits(spec, Limits(max_systems=21))
    assert "22 systems exceed the limit of 21" in str(raised.value)


def test_a_huge_template_is_refused_before_it_is_expanded(paper):
    import time

    huge = pole_template(parameters={"a": {"start": 1.0, "stop": 1.5, "num": 10**6},
                                     "w": {"start": 1e-4, "stop": 1e-3, "num": 10**6}})
    started = time.perf_counter()
    with pytest.raises(LimitError) as raised:
        load_spec(with_systems(paper, paper["systems"][0], huge), limits=Limits())
    assert time.perf_counter() - started < 1.0
    assert str(raised.value) == ("systems: 1000000000001 systems after expanding the templates "
                                 "(systems[1] gives 1000000000000) exceed the limit of 1000 "
                                 "(VOI_SWEEP_MAX_SYSTEMS)")
    assert raised.value.estimate == {"systems": 10**12 + 1}
    with pytest.raises(SpecError, match=f"over the {EXPANSION_CEILING} any sweep may hold"):
        load_spec(with_systems(paper, huge))


# --- the loss ------------------------------------------------------------------------------

def test_a_systems_loss_defaults_to_zero_and_is_left_out_of_a_lossless_document(paper):
    spec = load_spec(paper)
    assert spec.settings().losses == (0.0,)
    # the document of a lossless sweep is as it was before the loss: its old stores resume
    assert "loss" not in spec.model_dump(mode="json")["systems"][0]
    lossy = load_spec(with_systems(paper, dict(paper["systems"][0], loss=0.1)))
    assert lossy.settings().losses == (0.1,)
    assert lossy.model_dump(mode="json")["systems"][0]["loss"] == 0.1


@pytest.mark.parametrize("loss, reason", [(1, "must be in [0, 1)"), (-0.1, "must be in [0, 1)"),
                                          (True, "valid number"), ("0.1", "valid number")])
def test_a_loss_outside_0_1_or_not_a_number_is_refused_at_its_place(paper, loss, reason):
    faults = faults_of(with_systems(paper, scalar_system(), scalar_system("b", loss=loss)))
    assert [f.location for f in faults] == ["systems[1].loss"], faults
    assert reason in faults[0].reason


def test_the_critical_loss_is_refused_with_both_numbers(paper):
    # A = 1.3 on the paper's plant: the critical drop probability is 1 / 1.3**2 = 0.5917
    assert_only_fault(with_systems(paper, dict(paper["systems"][0], loss=0.6)), "systems[0].loss",
                      "0.6 reaches the critical drop probability 1/rho(A)^2 = 0.592 (rho(A) = 1.3)")
    assert load_spec(with_systems(paper, dict(paper["systems"][0], loss=0.59))).settings().losses == (0.59,)


def test_a_templates_loss_is_an_expression_of_its_parameters(paper):
    template = pole_template(loss="q / 2", parameters={"a": [1.1, 1.2], "q": [0, 0.2, 0.4]})
    template["W"] = "0.001 * I"
    spec = load_spec(with_systems(paper, paper["systems"][0], template))
    assert spec.labels[1:4] == ["pole[a=1.1,q=0]", "pole[a=1.1,q=0.2]", "pole[a=1.1,q=0.4]"]
    settings = spec.settings()
    assert settings.losses == (0.0, 0.0, 0.1, 0.2, 0.0, 0.1, 0.2)
    assert settings.resolved()["loss"] == list(settings.losses)
    from workers.model import derive
    problem = settings.problem(derive(spec.systems[3].plant), 3, 1)
    assert (problem.loss, problem.theta, problem.delay) == (0.2, settings.thetas[1], "one-step")


@pytest.mark.parametrize("loss, parameters, location, reason", [
    ("r", {"a": [1.1]}, "systems[0].loss", "unknown name 'r' (parameters: a)"),
    ("q * I", {"a": [1.1], "q": [0.1]}, "systems[0].loss", "not a matrix"),
    ("q", {"a": [1.1], "q": [0.1, 1.5]}, "systems[0].loss", "template 'pole' at a=1.1, q=1.5: must be in [0, 1)"),
    ("q", {"a": [1.2, 1.5], "q": [0.5]}, "systems[0].loss", "at a=1.5, q=0.5: 0.5 reaches the critical"),
])
def test_a_templates_bad_loss_is_refused_at_its_place(paper, loss, parameters, location, reason):
    template = pole_template(loss=loss, parameters=parameters)
    template["W"] = "0.001 * I"
    faults = faults_of(with_systems(paper, template))
    assert [f.location for f in faults] == [location], faults
    assert reason in faults[0].reason, faults[0]


def test_loss_is_a_reserved_parameter_name(paper):
    template = pole_template(A=[["loss", 0], [0, -1.1]], parameters={"loss": [1.1], "w": [1e-3]})
    assert_only_fault(with_systems(paper, template), "systems[0].parameters.loss", "reserved")


def test_voi_lossless_may_be_asked_for_and_is_not_a_default(paper):
    assert "voi_lossless" not in load_spec(paper).monte_carlo.policies
    asked = dict(paper, monte_carlo={"policies": ["voi", "voi_lossless"]})
    assert load_spec(asked).settings().policies == ("voi", "voi_lossless")
