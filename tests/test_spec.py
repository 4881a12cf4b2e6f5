"""The sweep file: every rule refuses with its place and reason; limits quote the estimate."""
from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest

from service.config import Limits, Settings
from workers.model import Plant
from workers.spec import (
    POLICIES,
    Fault,
    LimitError,
    SpecError,
    SweepSpec,
    check_limits,
    estimate,
    load_spec,
    stored_points_per_dim,
)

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
    assert spec.dims == (2, 1, 2)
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
    assert resolved["stored_points_per_dim"] == stored_points_per_dim(2, None) == 63
    json.dumps(resolved)  # recorded as a dataset attribute, so it must be JSON


def test_stored_grid_is_the_sweep_grid_when_fixed(paper):
    paper["value_iteration"]["points_per_dim"] = 41
    assert load_spec(paper).resolved()["stored_points_per_dim"] == 41


def test_automatic_stored_grid_is_odd_and_within_budget():
    for n in range(1, 7):
        count = stored_points_per_dim(n, None)
        assert count % 2 == 1
        assert count >= 5
        assert count**n <= 4096 or count == 5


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


def test_text_entry_is_refused(paper):
    paper["systems"][0]["A"] = [[1.3, "0"], [0, -1.1]]
    assert_only_fault(paper, "systems[0].A[0][1]", "valid number")


def test_flat_list_is_refused_with_how_to_write_a_column(paper):
    paper["systems"][0]["B"] = [0.1, 0.1]
    assert_only_fault(paper, "systems[0].B", "write a column as [[0.1], [0.1]]")


def test_missing_matrix_is_refused(paper):
    del paper["systems"][0]["R"]
    assert_only_fault(paper, "systems[0].R", "Field required")


def test_duplicate_label_is_refused_at_the_second_use(paper):
    assert_only_fault(dict(paper, systems=paper["systems"] * 2),
                      "systems[1].label", "duplicate label 'paper' (already used by systems[0])")


def test_systems_of_different_dimensions_are_refused(paper):
    assert_only_fault(dict(paper, systems=[paper["systems"][0], scalar_system()]),
                      "systems[1]", "all systems must share n, m, p")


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
