"""Deliberate bugs the test suite must catch (not collected by pytest).

Each mutant is one textual replacement in one source file, given in one or more forms
(path, old text, new text). The first form whose old text occurs exactly once in its
file is applied; when no form's file has its text (a module was split or moved), the
one tracked file of the tree that holds a form's old text exactly once is mutated
instead, so a mutant survives a move. The catalogue is grouped by target module.
The runner copies the
working tree to a scratch folder, applies the mutant there (the checkout is never
touched), runs the named test files against the copy (PYTHONPATH points at it, so the
processes the tests start use it too), and reports whether a test failed (caught) or
the suite passed (survived).

    python tests/mutants.py                      # every mutant, against its catching tests
    python tests/mutants.py edge_mass_one_pass   # one mutant
    python tests/mutants.py --tests tests/test_value_iteration.py ...   # other test files
    python tests/mutants.py --list
    python tests/mutants.py --check              # every mutant applies (no tests run)

Exit status: 0 when every mutant run was caught, 1 when one survived, 2 when one no
longer applies (its source line changed: update the mutant).
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Mutant:
    name: str
    bug: str
    forms: tuple
    """(path, old, new), tried in order."""
    tests: tuple


MUTANTS = (
    # tests/conftest.py
    Mutant(
        "browser_skips_unsaid",
        "without Chromium the run skips the browser tests without saying so at its end",
        (("tests/conftest.py", "    if reasons:\n        count = len(reasons)\n",
          "    if False:\n        count = len(reasons)\n"),),
        ("tests/test_pages.py::test_without_chromium_the_run_ends_with_one_line_counting_the_browser_tests_skipped",),
    ),
    # service/cli.py
    Mutant(
        "port_zero_accepted",
        "`serve --port 0` passes argparse (a port of 0 is any free port: the server says it runs where nobody looks)",
        (("service/cli.py", "    if not 1 <= value <= 65535:", "    if not 0 <= value <= 65535:"),),
        ("tests/test_cli_arguments.py",),
    ),
    Mutant(
        "unwritable_out_is_a_traceback",
        "`run --out /proc/nope` prints a traceback with status 1, not one line with status 2",
        (("service/cli.py", "    except OSError as error:  # a folder that cannot be made: read-only, or under a file\n",
          "    except ArithmeticError as error:\n"),),
        ("tests/test_cli_arguments.py",),
    ),
    Mutant(
        "run_loads_dask_before_validating",
        "`voi-sweep run` imports the coordinator (Dask, xarray, zarr) before it reads the sweep file",
        (("service/cli.py",
          "    settings = _settings()\n    spec = _load(args.spec)\n    # only a valid file",
          "    from service.coordinator import run\n    settings = _settings()\n    spec = _load(args.spec)\n"
          "    # only a valid file"),),
        ("tests/test_sweep.py::test_cli_refuses_a_bad_sweep_file_with_one_line_naming_the_field_before_loading_dask",),
    ),
    Mutant(
        "refusal_imports_fastapi_and_httpx",
        "main() imports service.errors and service.client to classify an error, loading FastAPI and httpx",
        (("service/cli.py", "    loaded = sys.modules.get(module)\n", "    loaded = __import__(module, fromlist=['_'])\n"),),
        ("tests/test_sweep.py::test_cli_refuses_a_bad_sweep_file_with_one_line_naming_the_field_before_loading_dask",),
    ),
    Mutant(
        "cancel_flag_renamed",
        "`voi-sweep cancel` takes --purge-data, not the --purge that the README and the service page show",
        (("service/cli.py", 'cancel.add_argument("--purge", action="store_true"',
          'cancel.add_argument("--purge-data", action="store_true"'),),
        ("tests/test_docs.py::test_every_voi_sweep_line_of_the_readme_and_the_docs_parses_with_the_cli",),
    ),
    Mutant(
        "cli_cluster_at_the_apis_priority",
        "`voi-sweep run` (run without a client) starts its workers at the lowered priority meant for an API "
        "beside them",
        (("service/cli.py", "connect(None, workers or settings.workers, lowered=False)",
          "connect(None, workers or settings.workers)"),),
        ("tests/test_tiny.py::test_the_clis_run_computes_on_workers_at_normal_priority_without_scipy_signal",),
    ),
    # service/client.py
    Mutant(
        "post_retried_after_a_read_error",
        "the client sends a POST again after a read error, which submits a sweep twice",
        (("service/client.py",
          "except (httpx.ConnectError, httpx.ConnectTimeout) as error:",
          "except (httpx.ConnectError, httpx.ConnectTimeout, httpx.ReadError) as error:"),),
        ("tests/test_client.py::test_a_post_is_never_sent_again_once_it_may_have_arrived",),
    ),
    Mutant(
        "progress_bar_counts_the_queue",
        "the client's progress bar starts its clock when it is shown, the queue counted as compute",
        (("service/client.py", 'bar.reset(total=counts["total"])', 'bar.total = counts["total"]'),),
        ("tests/test_client.py::test_wait_says_queued_and_counts_time_only_from_when_the_sweep_runs",),
    ),
    # service/cluster.py
    Mutant(
        "embedded_cluster_started_whether_coordinating_or_not",
        "every API process starts its embedded cluster, also one that does not coordinate",
        (("service/cluster.py", "        self._thread.start()\n\n    @property\n    def embedded",
          "        self._thread.start()\n        self.start()\n\n    @property\n    def embedded"),),
        ("tests/test_scale.py::test_an_api_that_does_not_coordinate_starts_its_embedded_cluster_only_when_it_takes_over",),
    ),
    Mutant(
        "workers_at_the_apis_priority",
        "the embedded workers start without the preload that lowers their priority",
        (("service/cluster.py", 'preload=["workers.tasks", *(["service.worker_priority"] if lowered else [])],',
          'preload=["workers.tasks"],'),),
        ("tests/test_reads.py::test_embedded_workers_run_at_a_lower_priority_than_the_api",),
    ),
    # service/config.py
    Mutant(
        "max_running_default_changed",
        "VOI_SWEEP_MAX_RUNNING defaults to 3, not the 2 of the configuration page",
        (("service/config.py", "max_running: int = Field(default=2, ge=1)",
          "max_running: int = Field(default=3, ge=1)"),),
        ("tests/test_docs.py::test_the_configuration_page_lists_every_setting_with_its_default_and_flags",),
    ),
    # service/coordinator.py
    Mutant(
        "system_task_retried_past_its_time_limit",
        "Dask retries a system task over its time limit: it holds its worker three limits long",
        (("service/coordinator.py", "pure=False,\n                                    watch=self.watch)",
          "pure=False,\n                                    retries=2, watch=self.watch)"),),
        ("tests/test_cancel.py::test_a_system_task_over_the_time_limit_is_not_tried_again",),
    ),
    Mutant(
        "failed_cells_end_succeeded",
        "a sweep whose cells failed ends succeeded",
        (("service/coordinator.py", "    elif outcome.failed or not outcome.complete:",
          "    elif outcome.done < 0:"),
         ("service/coordinator.py", "    elif outcome.failed or outcome.done < total:",
          "    elif outcome.done < 0:")),
        ("tests/test_tasks.py",),
    ),
    Mutant(
        "channel_recomputed_on_every_resume",
        "a resumed sweep computes (and writes) its stored channel again",
        (("service/coordinator.py",
          "done, stored, channel_done = store.done_mask(), store.systems_stored(), store.channel_done()",
          "done, stored, channel_done = store.done_mask(), store.systems_stored(), False"),),
        ("tests/test_channel_sweep.py::test_a_stored_channel_is_not_computed_again_when_failed_cells_resume",),
    ),
    Mutant(
        "channel_loops_out_of_order",
        "the channel task gets the systems in reverse order: each loop's rates and loss under another's label",
        (("service/coordinator.py",
          "inputs = [self.systems.get(s, plant) for s, plant in enumerate(plants)]",
          "inputs = [self.systems.get(s, plant) for s, plant in enumerate(plants)][::-1]"),),
        ("tests/test_channel_sweep.py::test_a_failed_channel_fails_the_sweep_with_its_reason_and_keeps_the_cells_then_resumes_alone",),
    ),
    Mutant(
        "blocks_counted_by_monte_carlo_steps",
        "blocks of cells are sized by their simulated steps against 2,000,000 a task, not by their cost: "
        "a sweep of small cells goes into one block, on one worker",
        (("service/coordinator.py", "    cell = min(cell_seconds(settings, s) for s in range(systems))\n",
          "    return max(1, min(thetas, 2_000_000 // max(settings.steps_per_cell(), 1)))\n"),),
        ("tests/test_tiny.py::test_a_400_cell_sweep_runs_blocks_on_both_workers",),
    ),
    # service/figures/channel.py
    Mutant(
        "channel_figure_bars_of_the_first_scheduler",
        "every scheduler in the channel figure is drawn with the first scheduler's error bars",
        (("service/figures/channel.py", "cost[:, p], yerr=se[:, p], color=colour", "cost[:, p], yerr=se[:, 0], color=colour"),),
        ("tests/test_channel_sweep.py::test_the_channel_figure_draws_each_schedulers_cost_the_bound_and_the_budget_curve",),
    ),
    Mutant(
        "failed_channel_figure_not_computed_yet",
        "the channel figure of a channel that failed says it is not computed yet",
        (("service/figures/channel.py", "    if failed:  # a retry runs", "    if None:  # a retry runs"),),
        ("tests/test_status.py::test_the_channel_figure_of_a_failed_channel_says_it_failed_and_why",),
    ),
    # service/figures/common.py
    Mutant(
        "figure_title_on_one_line",
        "a title wider than its figure stays on one line, clipped at both edges (the thresholds figure of one family)",
        (("service/figures/common.py", "    result.suptitle(heading, fontsize=fontsize, wrap=True)",
          "    result.suptitle(heading, fontsize=fontsize)"),),
        ("tests/test_plots.py::test_a_thresholds_title_wider_than_its_one_panel_wraps_inside_the_figure",),
    ),
    # service/figures/excess.py
    Mutant(
        "excess_without_the_row_of_every_law",
        "the excess figure only zooms on the best laws: the others are off scale, in the legend",
        (("service/figures/excess.py",
          "overview = any(view is not None and _beyond(excess, view) for *_, excess, _, view in drawn)",
          "overview = False"),),
        ("tests/test_plots.py::test_every_law_the_excess_legend_names_is_in_view",),
    ),
    # service/figures/kinds.py
    Mutant(
        "value_figure_with_theta_never_kept",
        "value.png?theta= is drawn again at every request",
        (("service/figures/kinds.py",
          "    if parameter is not None or policy is not None or at is not None:\n        return None",
          "    if parameter is not None or policy is not None or at is not None or theta is not None:\n"
          "        return None"),),
        ("tests/test_api.py::test_a_kept_value_figure_is_served_again_until_the_sweep_is_retried",),
    ),
    # service/figures/parametric.py
    Mutant(
        "loss_copy_splits_the_parameter_lines",
        "the parameter figure against q draws one line per loss, when the loss is q itself",
        (("service/figures/parametric.py",
          "and not _copies(self.values[name][self.systems], drawn)]",
          "]"),),
        ("tests/test_lossy_sweep.py::test_the_parameter_figure_draws_against_the_loss_and_offers_no_heatmap_of_a_copy",),
    ),
    # service/figures/value.py
    Mutant(
        "value_plot_of_a_failed_cell",
        "the value figure picks among finished cells, solved or not (a 500 when VI failed)",
        (("service/figures/value.py", "solved = np.flatnonzero(sweep.done[s] & np.isfinite(first_point))",
          "solved = np.flatnonzero(sweep.done[s])"),),
        ("tests/test_plots.py",),
    ),
    Mutant(
        "mixed_value_figure_with_the_largest_n",
        "the value figure draws every system on the dataset's grid dims, the largest n",
        (("service/figures/value.py", "    n = int(states(sweep.dataset)[s])", '    n = sweep.dataset["h"].ndim - 2'),),
        ("tests/test_mixed.py::test_the_value_figure_draws_each_system_on_its_own_axes",),
    ),
    Mutant(
        "four_state_slice_through_the_least_eMe",
        "the value figure of a 4-D cell slices through the two axes of least e'Me, not most",
        (("service/figures/value.py",
          "return tuple(sorted(np.argsort(-share, kind=\"stable\")[:2].tolist()))",
          "return tuple(sorted(np.argsort(share, kind=\"stable\")[:2].tolist()))"),),
        ("tests/test_plots.py::test_value_of_four_states_is_the_slice_through_the_axes_of_most_eMe",),
    ),
    # service/jobs.py
    Mutant(
        "retry_during_purge_allowed",
        "a retry of a sweep being purged is queued and started: it writes the store again after the purge",
        (("service/jobs.py", "            if sweep_id in self._purging:\n", "            if sweep_id in ():\n"),),
        ("tests/test_races.py::test_a_retry_while_a_purge_waits_for_the_run_to_stop_is_refused",),
    ),
    Mutant(
        "every_api_process_runs_sweeps",
        "an API process that does not hold the lock runs the sweeps submitted to it",
        (("service/jobs.py", "if self._closed or not self.coordinating:", "if self._closed:"),),
        ("tests/test_scale.py::test_a_submission_to_either_process_runs_exactly_once",),
    ),
    Mutant(
        "cancel_elsewhere_never_reaches_the_run",
        "the coordinator does not stop the runs of sweeps another process cancelled",
        (("service/jobs.py", "            if sweep_id not in running:\n                item.cancel.set()",
          "            if sweep_id not in running:\n                pass"),),
        ("tests/test_scale.py::test_a_cancel_through_the_other_process_stops_the_run",),
    ),
    Mutant(
        "takeover_leaves_running_sweeps",
        "a new coordinator does not queue again the sweeps the dead one left running",
        (("service/jobs.py", 'if status == "running":\n                self.registry.set_status(sweep_id, "queued")',
          'if status == "running":\n                pass'),),
        ("tests/test_scale.py::test_the_coordinator_killed_mid_sweep_another_takes_over_and_the_results_are_identical",),
    ),
    Mutant(
        "disk_full_by_its_words",
        "SQLite's full disk recognised by the word in its message",
        (("service/jobs.py", 'getattr(error, "sqlite_errorcode", None) == sqlite3.SQLITE_FULL',
          '"full" in str(error)'),),
        ("tests/test_reads.py::test_a_full_disk_is_known_by_errno_and_sqlites_code_not_by_words",),
    ),
    Mutant(
        "channel_error_capped_with_the_cells",
        "the registry keeps the first 200 errors, so the channel's, after 202 cells', is dropped",
        (("service/jobs.py",
          'cells[:_MAX_STORED_ERRORS] + [e for e in outcome.errors if "system" not in e]',
          "outcome.errors[:_MAX_STORED_ERRORS]"),),
        ("tests/test_status.py::test_a_failed_channel_is_named_beside_its_cells_and_kept_past_the_cap_on_stored_errors",),
    ),
    # service/reads.py
    Mutant(
        "kept_record_never_checked",
        "a kept record of an ended sweep is served without reading its stamp again",
        (("service/reads.py", "if kept is not None and kept[0] == stamp:", "if kept is not None:"),),
        ("tests/test_reads.py::test_an_ended_record_is_kept_until_another_process_retries_it",),
    ),
    Mutant(
        "values_kept_whatever_the_status",
        "a running store's values are kept too, so cells that land later are not seen",
        (("service/reads.py", 'succeeded=dataset.attrs.get("status") == "succeeded")', "succeeded=True)"),),
        ("tests/test_reads.py::TestZarrStoreSelection::test_a_running_stores_cells_are_read_as_they_land",),
    ),
    Mutant(
        "landed_cells_never_read",
        "a running store's kept cell variable is served whatever cells landed since",
        (("service/reads.py", "return kept.done is done or np.array_equal(kept.done, done)", "return True"),),
        ("tests/test_reads.py::TestZarrStoreSelection::test_a_running_stores_cells_are_kept_and_only_a_newly_done_cell_is_read",),
    ),
    Mutant(
        "landed_read_whole_each_time",
        "a running store's cell variable is read whole at every read, nothing kept",
        (("service/reads.py", "            if kept is None or (kept.done & ~done).any():",
          "            if True:"),),
        ("tests/test_reads.py::TestZarrStoreSelection::test_a_running_stores_cells_are_kept_and_only_a_newly_done_cell_is_read",),
    ),
    Mutant(
        "layout_kept_without_the_version",
        "a store's layout is kept whatever its version: one read when it had succeeded serves a retried run, "
        "whose landed cells stay NaN",
        (("service/reads.py", "        key = (store, version)\n        layout = self._layouts.get(key)\n",
          "        key = store\n        layout = self._layouts.get(key)\n"),),
        ("tests/test_reads.py::TestZarrStoreSelection::test_a_store_taken_up_again_shows_a_cell_that_lands_while_it_runs",),
    ),
    Mutant(
        "any_variable_over_system_is_a_cell_variable",
        "a variable over system alone (the matrices) is taken for a cell variable: reading it once a cell "
        "of a running store landed raises",
        (("service/reads.py",
          'return name not in self.coords and self.dims[name][:2] == ("system", cell_dim(self.coords))',
          'return name not in self.coords and self.dims[name][:1] == ("system",)'),),
        ("tests/test_reads.py::TestZarrStoreSelection::test_a_running_stores_matrices_are_read_as_before_once_a_cell_landed",),
    ),
    # service/routes/data.py
    Mutant(
        "theta_next_above",
        "the data route selects the theta next above the one asked for, not the nearest",
        (("service/routes/data.py",
          "positions.append(int(np.abs(layout.coords[dim] - number).argmin()))",
          "positions.append(min(int(np.searchsorted(layout.coords[dim], number)), size - 1))"),
         ("service/routes/data.py",
          'positions.append(int(np.abs(dataset["theta"].values - theta).argmin()))',
          'positions.append(min(int(np.searchsorted(dataset["theta"].values, theta)), size - 1))')),
        ("tests/test_api.py", "tests/test_client.py"),
    ),
    Mutant(
        "row_and_col_swapped_when_served",
        "the data route selects row= along col and col= along row",
        (("service/routes/data.py",
          "requested.setdefault(key, []).append(value)",
          'requested.setdefault({"row": "col", "col": "row"}.get(key, key), []).append(value)'),),
        ("tests/test_client.py",),
    ),
    Mutant(
        "channel_slots_selected_by_position",
        "REST's slots=1 selects the channel values at position 1 (the second slot count), not m = 1",
        (("service/routes/data.py", '        elif dim == "slots":', '        elif dim == "slots-by-value":'),),
        ("tests/test_channel_sweep.py::test_rest_selects_the_channel_cost_by_slot_count",),
    ),
    Mutant(
        "parameters_selected_exactly",
        "a REST selection by plant parameter takes only exact values, not the nearest",
        (("service/routes/data.py", 'method="nearest").dim_indexers["system"]', 'method=None).dim_indexers["system"]'),),
        ("tests/test_reads.py::TestMemoryStoreSelection::test_parameters_select_through_the_parameter_index_nearest",),
    ),
    Mutant(
        "grid_axis_of_a_smaller_system_answered",
        "/data/grid_e1?system=scalar answers the padding (a NaN per theta) instead of a 422",
        (("service/routes/data.py", "if min(map(grid_axis, axes)) >= n:", "if min(map(grid_axis, axes)) > n:"),),
        ("tests/test_mixed.py::test_rest_refuses_a_grid_axis_the_one_system_selected_lacks_naming_its_n",),
    ),
    Mutant(
        "landed_whatever_the_count",
        "the /data route gives the kept done mask of a running sweep whatever its count of done cells",
        (("service/routes/data.py", "request.query_params.multi_items(), record.progress.done))",
          "request.query_params.multi_items(), 0))"),),
        ("tests/test_api.py::test_a_running_sweep_can_be_read_over_http_and_done_cells_are_complete",),
    ),
    Mutant(
        "download_route_moved",
        "the NetCDF download moves to /download.nc, off the route the service page documents",
        (("service/routes/data.py", '@router.get("/download",', '@router.get("/download.nc",'),),
        ("tests/test_docs.py::test_the_service_pages_rest_table_is_the_apis_routes_and_its_figures_the_kinds",),
    ),
    # service/routes/health.py
    Mutant(
        "health_counts_this_process_only",
        "/health counts the running sweeps as 1 or 0 depending on which API process answers",
        (("service/routes/health.py",
          'running = await run_in_threadpool(sweeps.registry.count, status="running")',
          "running = sweeps.running"),),
        ("tests/test_scale.py::test_every_process_counts_the_data_roots_running_sweeps_alike",),
    ),
    # service/routes/pages.py
    Mutant(
        "channel_gap_to_another_slots_bound",
        "the page's channel table gives each scheduler's gap against the bound of one slot",
        (("service/routes/pages.py", "100 * (c - bound[m]) / bound[m] if bound[m] > 0",
          "100 * (c - bound[0]) / bound[0] if bound[0] > 0"),),
        ("tests/test_channel_sweep.py::test_the_pages_channel_table_shows_the_datasets_values_in_the_browser",),
    ),
    Mutant(
        "same_site_form_accepted",
        "a login or form post with Sec-Fetch-Site: same-site is taken (a sibling subdomain posts with the user's session)",
        (("service/routes/pages.py", 'return site not in ("same-origin", "none")',
          'return site not in ("same-origin", "same-site", "none")'),),
        ("tests/test_pages.py::test_a_form_from_a_sibling_site_is_refused_and_one_from_this_origin_or_typed_is_taken",),
    ),
    # service/routes/plots.py
    Mutant(
        "kept_figures_outlive_a_retry",
        "figures are kept under one name for every version of a sweep's data",
        (("service/routes/plots.py",
          'version = record.finished_at.strftime("%Y%m%dT%H%M%S%fZ") if name else None',
          'version = "kept" if name else None'),),
        ("tests/test_api.py::test_a_kept_value_figure_is_served_again_until_the_sweep_is_retried",),
    ),
    # service/schemas.py
    Mutant(
        "reason_counts_the_channel_as_a_cell",
        "the cells' progress (the API's reason \"N of M cells failed\", the page) counts the channel's unit of progress as a cell",
        (("service/schemas.py",
          "total=progress.total - channel,",
          "total=progress.total,"),),
        ("tests/test_status.py::test_a_failed_sweeps_reason_counts_its_cells_and_not_the_channel_beside_them",),
    ),
    # service/security.py
    Mutant(
        "token_prefix_accepted",
        "the token check (bearer, login, the session's signature) accepts any proper prefix",
        (("service/security.py",
          "return hmac.compare_digest(offered.encode(), expected.encode())",
          "return bool(offered) and expected.startswith(offered)"),),
        ("tests/test_api.py::test_a_proper_prefix_of_the_token_is_refused_as_bearer_as_login_and_as_session",),
    ),
    # service/sweepfile/document.py
    Mutant(
        "expressions_only_in_templates",
        "`\"C\": \"I\"` in a system without parameters is refused as not a valid list, while a template takes it",
        (("service/sweepfile/document.py", '    return "template" if "parameters" in value or any(\n',
          '    return "template" if "parameters" in value or False and any(\n'),),
        ("tests/test_spec.py::test_expressions_and_I_work_in_a_system_without_parameters_as_in_a_template",),
    ),
    Mutant(
        "trials_coerced_from_a_string",
        "`monte_carlo.trials: \"50\"` (or true) is coerced to a number, where `theta: [\"0.5\"]` is refused",
        (("service/sweepfile/document.py", "    trials: StrictInt = Field(default=2000, ge=1)",
          "    trials: int = Field(default=2000, ge=1)"),),
        ("tests/test_refusals.py", "tests/test_bad_input.py::test_a_bad_sweep_file_gets_a_422_naming_its_place_and_the_connection_survives"),
    ),
    Mutant(
        "curve_points_unbounded",
        "monte_carlo.parameters unbounded (1e12 made the API allocate 7 TiB)",
        (("service/sweepfile/document.py", "default=100, ge=1, le=MAX_CURVE_POINTS)", "default=100, ge=1)"),),
        ("tests/test_spec.py",),
    ),
    Mutant(
        "critical_loss_accepted",
        "a hand-written system's loss beyond 1/rho(A)^2 passes the sweep file",
        (("service/sweepfile/document.py",
          "        _check_critical(model, self.loss)\n        return self",
          "        return self"),),
        ("tests/test_spec.py::test_the_critical_loss_is_refused_with_both_numbers",),
    ),
    Mutant(
        "monte_carlo_horizon_default_changed",
        "monte_carlo.horizon defaults to 500, not the 1000 of the sweep file page",
        (("service/sweepfile/document.py", "    horizon: StrictInt = Field(default=1000, ge=1)\n",
          "    horizon: StrictInt = Field(default=500, ge=1)\n"),),
        ("tests/test_docs.py::test_the_sweep_file_pages_fields_are_the_documents_with_their_defaults",),
    ),
    # service/sweepfile/fields.py
    Mutant(
        "bidi_override_in_a_label_accepted",
        "a label holding U+202E (which turns the rest of a line right to left) is accepted",
        (("service/sweepfile/fields.py", "\\u202a-\\u202e", "\\u202a-\\u202d"),),
        ("tests/test_bad_input.py::test_a_bad_sweep_file_gets_a_422_naming_its_place_and_the_connection_survives",),
    ),
    Mutant(
        "log_range_from_zero_accepted",
        "a geometric range of a template's parameter may start at or below 0 (geomspace gives NaN or complex values)",
        (("service/sweepfile/fields.py", '        if self.spacing == "log" and self.start <= 0:', "        if False:"),),
        ("tests/test_spec.py::test_each_template_fault_is_refused_at_its_place",),
    ),
    Mutant(
        "rate_range_above_one_accepted",
        "a sweep by rate's range may run past a rate of 1 (more than one attempt a step)",
        (("service/sweepfile/fields.py",
          "RateValue = Annotated[float, AfterValidator(_positive_finite), AfterValidator(_at_most_one)]",
          "RateValue = Annotated[float, AfterValidator(_positive_finite)]"),),
        ("tests/test_by_rate.py::test_a_bad_rate_is_refused_at_its_field",),
    ),
    Mutant(
        "parameter_range_count_unbounded",
        "a template's parameter range takes any count (the parameter's own cap of 1e6 values gone)",
        (("service/sweepfile/fields.py", "    num: int = Field(ge=1, le=10**6)\n", ""),),
        ("tests/test_spec.py::test_each_template_fault_is_refused_at_its_place",),
    ),
    # service/sweepfile/reading.py
    Mutant(
        "nesting_unbounded",
        "read_document parses a sweep file however deep it nests (RecursionError past ~1000)",
        (("service/sweepfile/reading.py", "    if depth > MAX_NESTING:", "    if False:"),),
        ("tests/test_spec.py",),
    ),
    Mutant(
        "number_length_unbounded",
        "read_document parses an integer of any length (ValueError past 4300 digits)",
        (("service/sweepfile/reading.py",
          "        if len(literal) > MAX_NUMBER_LENGTH:\n            return self.refuse(",
          "        if False:\n            return self.refuse("),),
        ("tests/test_spec.py",),
    ),
    Mutant(
        "bytes_not_utf8_replaced",
        "read_document replaces the bytes that are not UTF-8 instead of refusing them",
        (("service/sweepfile/reading.py", 'return data.decode("utf-8"), []',
          'return data.decode("utf-8", errors="replace"), []'),),
        ("tests/test_spec.py",),
    ),
    Mutant(
        "nan_and_infinity_read",
        "read_document reads NaN and Infinity, which are not JSON",
        (("service/sweepfile/reading.py", "parse_constant=self.constant, ", ""),),
        ("tests/test_spec.py",),
    ),
    Mutant(
        "duplicate_key_last_wins",
        "read_document keeps the last of a key given twice in one object",
        (("service/sweepfile/reading.py", "        if len(document) < len(pairs):", "        if False:"),),
        ("tests/test_spec.py",),
    ),
    Mutant(
        "lone_surrogate_read",
        "read_document looks for lone surrogates only when a value was refused",
        (("service/sweepfile/reading.py", "    if hooks.refused or _SURROGATE_IN_TEXT.search(text):",
          "    if hooks.refused:"),),
        ("tests/test_spec.py",),
    ),
    # service/sweepfile/limits.py
    Mutant(
        "theta_over_the_ceiling_validated",
        "theta 1e300 passes validation: its cell runs for minutes and gives a negative J*",
        (("service/sweepfile/limits.py", 'too_high = spec.axis == "theta" and theta_refusal(Problem(model, theta, spec.delay))',
          "too_high = None"),),
        ("tests/test_refusals.py",),
    ),
    Mutant(
        "grid_estimate_counts_n_not_the_solved_dimension",
        "the limits' grid estimate counts points_per_dim**n for a plant solved on a smaller reachable subspace",
        (("service/sweepfile/limits.py",
          "None if points is None else points**_largest_solved_dim(spec)",
          "None if points is None else points**_largest_n(spec)"),),
        ("tests/test_spec.py::test_the_grid_estimate_counts_the_dimensions_a_system_is_solved_in",),
    ),
    Mutant(
        "systems_limit_refuses_its_own_count",
        "a sweep of exactly VOI_SWEEP_MAX_SYSTEMS systems is refused as over the limit",
        (("service/sweepfile/limits.py", 'if figures["systems"] > limits.max_systems:',
          'if figures["systems"] >= limits.max_systems:'),),
        ("tests/test_bad_input.py::test_a_sweep_of_exactly_the_systems_limit_is_taken_and_one_more_is_refused",),
    ),
    Mutant(
        "expansion_limit_refuses_its_own_count",
        "templates that expand to exactly VOI_SWEEP_MAX_SYSTEMS systems are refused before they are expanded",
        (("service/sweepfile/limits.py", "    if total <= ceiling:\n        return\n",
          "    if total < ceiling:\n        return\n"),),
        ("tests/test_bad_input.py::test_a_sweep_of_exactly_the_systems_limit_is_taken_and_one_more_is_refused",),
    ),
    # service/templates/sweep.html
    Mutant(
        "figure_placeholder_never_cleared",
        "the sweep page's figures stay 'drawing' after their image has loaded",
        (("service/templates/sweep.html",
          'const drawn = () => { figure.dataset.state = "drawn"; };',
          "const drawn = () => {};"),),
        ("tests/test_pages.py::test_each_figure_shows_a_placeholder_until_it_is_drawn",),
    ),
    Mutant(
        "failed_sweep_without_its_reason",
        "the page of a failed sweep says it failed, but not why",
        (("service/templates/sweep.html",
          '<span class="reason">{{ sweep.error or ',
          '<span class="reason">{{ None or '),),
        ("tests/test_pages.py::test_a_failed_sweep_shows_failed_its_reason_and_the_cells_that_finished",),
    ),
    # storage/dataset.py
    Mutant(
        "swept_loss_not_a_parameter",
        "a swept loss is stored but cannot be selected or drawn against",
        (("storage/dataset.py",
          '**({"role": PARAMETER_ROLE} if np.unique(losses).size > 1 else {}),',
          "**{},"),),
        ("tests/test_lossy_sweep.py::test_rest_and_the_client_select_by_loss",),
    ),
    Mutant(
        "mixed_padding_at_the_start_of_the_dims_it_lacks",
        "a smaller system's grid functions sit at position 0 of the grid dims it lacks, not the middle",
        (("storage/dataset.py", "    return length // 2", "    return 0"),),
        ("tests/test_mixed.py::test_the_scalar_is_padded_with_nan_around_its_own_values",),
    ),
    Mutant(
        "unpadded_keeps_the_padding_along_its_own_axes",
        "a 3-state system beside a 2-state one comes back as 101 x 101 x 21, 96% NaN, not its own 21^3",
        (("storage/dataset.py", "        indexers.update({dim: slice(0, int(array[POINTS])) for dim in array.dims\n",
          "        indexers.update({dim: slice(0, None) for dim in array.dims\n"),),
        ("tests/test_mixed.py::test_a_three_state_system_beside_a_two_state_one_comes_back_on_its_own_21_cubed",),
    ),
    # storage/names.py
    Mutant(
        "undocumented_variable",
        "the store gains a cell variable that the dataset page does not describe",
        (("storage/names.py",
          '    "vi_iterations": "value-iteration iterations (a scalar plant on a lossless link: thresholds solved)",\n',
          '    "vi_iterations": "value-iteration iterations (a scalar plant on a lossless link: thresholds solved)",\n'
          '    "vi_seconds": "value-iteration time",\n'),),
        ("tests/test_docs.py::test_the_dataset_page_lists_every_variable_of_the_store",),
    ),
    # storage/registry.py
    Mutant(
        "claim_of_a_sweep_not_queued",
        "a coordinator takes a sweep up whatever its status: racing processes take it twice",
        (("storage/registry.py", "runner = ? WHERE id = ? AND status = 'queued'", "runner = ? WHERE id = ?"),),
        ("tests/test_scale.py::test_processes_racing_to_claim_the_same_sweeps_take_each_once",),
    ),
    # storage/store.py
    Mutant(
        "zarr_key_dot_segments_allowed",
        "the Zarr route's check for '.' segments removed (path resolution still stops escapes)",
        (("storage/store.py",
          "any(not s or s.startswith(\".\") or not _KEY_SEGMENT.fullmatch(s)",
          "any(not s or not _KEY_SEGMENT.fullmatch(s)"),
         ("storage/zarr_store.py",
          "any(not s or s.startswith(\".\") or not _KEY_SEGMENT.fullmatch(s)",
          "any(not s or not _KEY_SEGMENT.fullmatch(s)")),
        ("tests/test_api.py::test_zarr_route_serves_only_the_stores_keys",),
    ),
    Mutant(
        "matrices_stored_transposed",
        "a system's matrices stored with rows and columns swapped",
        (("storage/store.py",
          "prepared[name] = self._full(name, value, 1, system_index)",
          "prepared[name] = self._full(name, np.asarray(value).T, 1, system_index)"),
         ("storage/store.py",
          "prepared[name] = self._full(name, value, 1)",
          "prepared[name] = self._full(name, np.asarray(value).T, 1)")),
        ("tests/test_client.py",),
    ),
    Mutant(
        "mixed_grid_function_on_the_wrong_axes",
        "a smaller system's grid functions are placed on the trailing grid dims instead of the leading ones",
        (("storage/store.py",
          "embedded[(Ellipsis, *(padding_index(size) for size in shape[own:]))] = array",
          "embedded[(*(padding_index(size) for size in shape[own:]), Ellipsis)] = array"),),
        ("tests/test_mixed.py::test_each_system_stores_what_a_sweep_of_its_plant_alone_stores_bit_for_bit",),
    ),
    # workers/by_rate.py
    Mutant(
        "rate_price_from_a_theta_grid",
        "a sweep by rate's price read off a grid of thetas (log-log interpolation) instead of root finding on fresh solves",
        (("workers/by_rate.py",
          "            found = self.solver.solve(rate)\n",
          "            grid = np.geomspace(1e-2, 1e4, 25)\n"
          "            on_grid = np.array([self.solver.total_rate(t) for t in grid])\n"
          "            x = float(np.exp(np.interp(math.log(rate), np.log(on_grid[::-1]), np.log(grid[::-1]))))\n"
          "            found = dataclasses.replace(self.solver.solve(rate), theta=x, solutions=self.solver.solutions(x),\n"
          "                                        weight=1.0, jump=0.0)\n"),),
        ("tests/test_by_rate.py::test_the_price_meets_each_target_rate_on_a_fresh_solve",),
    ),
    Mutant(
        "rate_law_refined_on_the_wrong_side",
        "a law's parameter at a target rate refined between curve points whose rates are all below the target",
        (("workers/by_rate.py",
          "lo, hi = param[max(k - 1, 0)], param[min(k + 2, param.size - 1)]",
          "lo, hi = param[min(k + 1, param.size - 1)], param[min(k + 3, param.size - 1)]"),),
        ("tests/test_by_rate.py::test_in_1d_quadratic_and_norm_e_are_the_optimal_law_at_the_same_rate",),
    ),
    # workers/channel.py
    Mutant(
        "price_search_past_the_ceiling",
        "a budget or rate below the one at the largest price: the bracket climbs to 4^80 and fails as a theta",
        (("workers/channel.py", "start = start / 4 if low is None else min(start * 4, self.ceiling)",
          "start = start / 4 if low is None else start * 4"),),
        ("tests/test_by_rate.py::test_a_rate_below_the_one_at_the_largest_price_solved_is_refused_saying_the_lowest_it_can_meet",),
    ),
    Mutant(
        "channel_price_interpolated_from_a_theta_grid",
        "theta*(R) interpolated on a grid of thetas (log theta against the rates' sum), not solved",
        (("workers/channel.py",
          "low, high = self.price(budget)",
          "grid = np.geomspace(0.01, 100, 9)\n"
          "        low = high = float(np.exp(np.interp(-budget, [-self.total_rate(t) for t in grid], np.log(grid))))"),),
        ("tests/test_channel.py",),
    ),
    Mutant(
        "channel_voi_index_ranks_by_the_error",
        "voi_index ranks the loops by e'We, as largest_error does, not by their VoI",
        (("workers/channel.py",
          "scores[loop, where] = extended_voi(solution, e[loop][:, where].T)",
          "scores[loop, where] = quadratic[loop, where]"),),
        ("tests/test_channel.py",),
    ),
    Mutant(
        "channel_lost_packet_frees_its_slot",
        "a lost packet does not use its slot: the next loop in the ranking attempts in its place",
        (("workers/channel.py",
          "used += here  # a lost packet still uses its slot",
          "used += here & ~lost[order[place], everywhere]"),),
        ("tests/test_channel.py",),
    ),
    Mutant(
        "round_robin_turns_by_one_loop",
        "round_robin turns by one loop a step instead of m: each loop sends m steps in a row then waits, "
        "its rates still m / N, its cost higher",
        (("workers/channel.py", "scores[:, robin] = -((loops - k * slots[robin]) % count)",
          "scores[:, robin] = -((loops - k) % count)"),),
        ("tests/test_channel.py::test_round_robin_sends_m_loops_in_turn_at_the_cost_of_its_schedule",),
    ),
    Mutant(
        "channel_bound_from_J",
        "the channel's dual bound is built from each solve's J, not the lower end J_low of its bracket: "
        "a bound the solves do not certify",
        (("workers/channel.py", "J_low = [np.array([s.J_low for s in side]) for side in sides]",
          "J_low = [np.array([s.J for s in side]) for side in sides]"),),
        ("tests/test_channel.py::test_the_bound_is_built_from_each_solves_lower_end_of_its_bracket",),
    ),
    # workers/grid_maps.py
    Mutant(
        "block_map_transposed",
        "a 2 x 2 block's interpolation map reads F at A_b' z instead of A_b z",
        (("workers/grid_maps.py",
          "moved = A[np.ix_(index, span)] @ nodes",
          "moved = A[np.ix_(span, index)].T @ nodes"),),
        ("tests/test_four_states.py::test_the_block_interpolation_is_the_4_d_spline_at_Ae_and_its_transpose_is_the_spread",),
    ),
    Mutant(
        "correlated_smoothing_along_the_wrong_axes",
        "the correlated smoothing's kernel has its axes reversed (the noise of axis 0 on axis 3)",
        (("workers/grid_maps.py",
          "kernel = _density(offsets, spacing, noise, reach)",
          "kernel = _density(offsets, spacing, noise[::-1, ::-1], reach)"),),
        ("tests/test_four_states.py::test_the_correlated_smoothing_is_the_trapezoid_rule_with_the_density_then_the_prefilter",),
    ),
    Mutant(
        "block_coordinates_whatever_the_noise",
        "the eigenvector coordinates are kept however narrow xi is across them (the pendulum's kernel mass 1.34)",
        (("workers/grid_maps.py",
          "if np.linalg.eigvalsh(noise)[0] >= _NARROWEST_NOISE**2:",
          "if True:"),),
        ("tests/test_four_states.py::test_nearly_parallel_eigenvectors_become_one_plane_so_that_the_grid_samples_the_noise",),
    ),
    Mutant(
        "triangular_maps_without_the_earlier_axes",
        "in triangular coordinates each block's map moves with its own axes only, as if A were block diagonal",
        (("workers/grid_maps.py", "first = 0 if triangular else block[0]", "first = block[0]"),),
        ("tests/test_four_states.py::test_the_block_interpolation_is_the_4_d_spline_at_Ae_and_its_transpose_is_the_spread",),
    ),
    Mutant(
        "triangular_noise_left_correlated",
        "the elimination of xi's covariance skips the update of the axes after each pivot",
        (("workers/grid_maps.py",
          "residual[k + 1:, k + 1:] -= np.outer(lower[k + 1:, k], residual[k, k + 1:])",
          "pass"),),
        ("tests/test_four_states.py::test_the_triangular_coordinates_put_white_noise_on_the_first_axes_and_keep_A_lower_triangular",),
    ),
    Mutant(
        "separable_expectation_transpose_untransposed",
        "the stationary pass's block-by-block map moves mass by the maps themselves, not their transposes",
        (("workers/grid_maps.py",
          "mass = along_axis(matrix.T, mass, axis + shift)",
          "mass = along_axis(matrix, mass, axis + shift)"),),
        ("tests/test_four_states.py::test_the_separable_expectation_is_the_whole_smoothing_then_the_whole_interpolation",),
    ),
    Mutant(
        "warm_start_density_extrapolated",
        "the warm start's stationary density is extrapolated beyond the old grid instead of 0 there",
        (("workers/grid_maps.py",
          "inside = (new >= old[0]) & (new <= old[-1])",
          "inside = np.ones(len(new), dtype=bool)"),),
        ("tests/test_four_states.py::test_the_warm_start_reads_the_old_voi_at_the_new_nodes_and_its_density_linearly_with_0_beyond",),
    ),
    Mutant(
        "correlated_smoothing_outputs_wrapped",
        "the correlated smoothing places the nodes at index 0 whatever the output grid, so outputs wider than the nodes wrap",
        (("workers/grid_maps.py",
          "low = [max(0, (o - k) // 2) for k, o in zip(shape, out_shape)]",
          "low = [0 for k, o in zip(shape, out_shape)]"),),
        ("tests/test_four_states.py::test_the_correlated_smoothing_is_the_trapezoid_rule_with_the_density_then_the_prefilter",),
    ),
    Mutant(
        "correlated_length_from_the_nodes_only",
        "the correlated smoothing's circular length fits the nodes but not the outputs, when the out box is wider",
        (("workers/grid_maps.py", "fit = max(p + k, q + o)", "fit = p + k"),),
        ("tests/test_four_states.py::test_the_correlated_smoothing_is_the_trapezoid_rule_with_the_density_then_the_prefilter",),
    ),
    Mutant(
        "correlated_length_from_the_outputs_only",
        "the correlated smoothing's circular length fits the outputs but not the nodes, when the node box is wider "
        "(the batch reactor at W = V = 1e-3 I: 81 nodes on a length of 80)",
        (("workers/grid_maps.py", "fit = max(p + k, q + o)", "fit = q + o"),),
        ("tests/test_four_states.py::test_the_correlated_smoothing_is_the_trapezoid_rule_with_the_density_then_the_prefilter",),
    ),
    Mutant(
        "fast_length_for_the_nodes_side_only",
        "scipy.fft.next_fast_len applied to the nodes' side of the correlated convolution only: the outputs' "
        "side, the kernel's reach and the wrap-around bound kept at their raw lengths (13, a prime, on the "
        "test's grids)",
        (("workers/grid_maps.py",
          "lengths.append(scipy.fft.next_fast_len(max(fit, apart + r + 1, 2 * r + 1), real=axis == len(shape) - 1))",
          "lengths.append(max(scipy.fft.next_fast_len(p + k, real=axis == len(shape) - 1), q + o, apart + r + 1, "
          "2 * r + 1))"),),
        ("tests/test_four_states.py::test_the_correlated_smoothing_is_the_trapezoid_rule_with_the_density_then_the_prefilter",),
    ),
    Mutant(
        "symmetric_half_mirrored_by_columns_only",
        "the symmetric expectation fills the columns it did not compute from the ones it did without reversing "
        "the rows (z -> -z reverses both indices of the P x Q matrix)",
        (("workers/grid_maps.py",
          "rows[Q - mirrored:Q - low] = part[::-1][:H1, :mirrored - low][:, ::-1].T",
          "rows[Q - mirrored:Q - low] = part[:H1, :mirrored - low][:, ::-1].T"),),
        ("tests/test_four_states.py::test_the_iterations_map_is_the_spline_of_the_smoothing_at_Ae_and_the_stationary_pass_its_transpose",),
    ),
    Mutant(
        "symmetric_adjoint_half_mirrored_by_rows_only",
        "the symmetric transpose builds the columns' lower rows from the rows it computed without reversing "
        "the columns' order",
        (("workers/grid_maps.py",
          "left[P - mirrored:P - low] = part[::-1][:H, :mirrored - low][:, ::-1].T",
          "left[P - mirrored:P - low] = part[:H, :mirrored - low][:, ::-1].T"),),
        ("tests/test_four_states.py::test_the_iterations_map_is_the_spline_of_the_smoothing_at_Ae_and_the_stationary_pass_its_transpose",),
    ),
    Mutant(
        "symmetric_parts_all_from_the_first_column",
        "the block maps' parts on several threads each read the columns from the first one on (the same width, "
        "the wrong columns)",
        (("workers/grid_maps.py",
          "columns = np.ascontiguousarray(matrix[:, low:high]).reshape(axes + (high - low,))",
          "columns = np.ascontiguousarray(matrix[:, :high - low]).reshape(axes + (high - low,))"),),
        ("tests/test_four_states.py::test_the_iterations_map_is_the_spline_of_the_smoothing_at_Ae_and_the_stationary_pass_its_transpose",),
    ),
    # workers/joint/solve.py
    Mutant(
        "joint_send_expectation_over_the_senders_transition",
        "the expectation after loop 1's send is taken over its transition (A1 e1 + xi1), not its reset to xi1",
        (("workers/joint/solve.py",
          "first = theta + quad2 + (1 - q1) * sent[0] + q1 * (quad1 + waiting)",
          "first = theta + quad2 + (1 - q1) * waiting + q1 * (quad1 + waiting)"),),
        ("tests/test_joint.py::test_the_joint_optimum_of_two_scalar_loops_matches_a_dense_reference",),
    ),
    Mutant(
        "joint_idle_action_removed",
        "the joint operator's minimum leaves out nobody sends, also when theta > 0",
        (("workers/joint/solve.py",
          "Th = np.minimum(np.minimum(nobody, first), second)",
          "Th = np.minimum(first, second)"),),
        ("tests/test_joint.py::test_the_joint_optimum_of_two_scalar_loops_matches_a_dense_reference",),
    ),
    Mutant(
        "joint_loss_on_the_wrong_loop",
        "the joint operator applies loop 2's loss to loop 1's sends and loop 1's to loop 2's",
        (("workers/joint/solve.py",
          "        quad1, quad2 = self.quad\n        q1, q2 = self.losses\n        nobody = quad1 + quad2 + waiting",
          "        quad1, quad2 = self.quad\n        q2, q1 = self.losses\n        nobody = quad1 + quad2 + waiting"),),
        ("tests/test_joint.py::test_the_joint_optimum_of_two_scalar_loops_matches_a_dense_reference",),
    ),
    Mutant(
        "joint_pilot_kept_through_the_fine_solve",
        "the pilot's last solve (its operator and arrays) is kept alive while the fine grid solves",
        (("workers/joint/solve.py",
          "        widths, pilot_rounds = _box_rounds(joint, problems, widths, spacing * _PILOT_COARSENING[d], theta,",
          "        widths, pilot_rounds, _pilot = _box_rounds(joint, problems, widths, spacing * _PILOT_COARSENING[d], theta,"),
         ("workers/joint/solve.py",
          "max(tol, _PILOT_TOL), max_iter, max_memory, fine=spacing)[:2]",
          "max(tol, _PILOT_TOL), max_iter, max_memory, fine=spacing)"),),
        ("tests/test_joint.py::test_the_joint_memory_estimate_bounds_what_the_solve_allocates",),
    ),
    Mutant(
        "joint_landings_copied_to_csr",
        "the sends' transposes for the stationary law are copied to CSR (row pointers over the output grid)",
        (("workers/joint/solve.py",
          "        self.landings = [matrix.T for matrix, _ in self.sends]",
          "        self.landings = [matrix.T.tocsr() for matrix, _ in self.sends]"),),
        ("tests/test_joint.py::test_the_joint_memory_estimate_bounds_what_the_solve_allocates",),
    ),
    # workers/joint/runs.py
    Mutant(
        "joint_round_robin_without_the_lost_send",
        "round robin's exact regulation leaves out the cost of a lost send step",
        (("workers/joint/runs.py",
          "cost = q * float(np.trace(W @ P_send))",
          "cost = 0.0"),),
        ("tests/test_joint.py::test_the_bound_the_joint_optimum_and_the_schedulers_are_in_order",),
    ),
    Mutant(
        "joint_asked_of_three_systems_taken",
        "channel.joint is taken for a sweep of three systems (the joint solver is of two loops)",
        (("service/sweepfile/document.py",
          "    if len(systems) != 2:\n        return [Fault(\"channel.joint\"",
          "    if len(systems) > 3:\n        return [Fault(\"channel.joint\""),),
        ("tests/test_joint_sweep.py::test_a_joint_the_solver_cannot_take_is_refused_at_channel_joint",),
    ),
    Mutant(
        "joint_gap_in_the_run_table_to_the_bound",
        "run's table gives each scheduler's gap to the bound where it says the gap to the joint optimum",
        (("service/cli.py",
          "f\"{f'{100 * (cost[p] - joint) / joint:+.2f}%':>11} {over_bound:>11}\")",
          "f\"{f'{100 * (cost[p] - bound) / bound:+.2f}%':>11} {over_bound:>11}\")"),),
        ("tests/test_joint_sweep.py::test_runs_table_gives_each_schedulers_gap_to_the_joint_optimum",),
    ),
    Mutant(
        "joint_law_plane_axes_swapped",
        "the stored joint law's plane scales loop 1's error by loop 2's noise sd and loop 2's by loop 1's",
        (("workers/joint/runs.py",
          "    return (S1 * sd1)[..., None] * u1, (S2 * sd2)[..., None] * u2",
          "    return (S1 * sd2)[..., None] * u1, (S2 * sd1)[..., None] * u2"),),
        ("tests/test_joint_sweep.py::test_the_joint_solve_matches_the_workers_directly",),
    ),
    Mutant(
        "joint_voi_switch_of_the_other_loops",
        "voi_index's ranking on the joint plane reads each loop's VoI from the other loop's solution",
        (("workers/joint/runs.py",
          "    return extended_voi(first, e1) - extended_voi(second, e2)",
          "    return extended_voi(second, e1) - extended_voi(first, e2)"),),
        ("tests/test_joint_sweep.py::test_the_joint_solve_matches_the_workers_directly",),
    ),
    # service/figures/joint.py
    Mutant(
        "joint_figure_axes_swapped",
        "the joint figure draws the law with loop 1 along y and loop 2 along x under axes labelled the other way",
        (("service/figures/joint.py",
          "    axes.pcolormesh(s1, s2, law.T, cmap=",
          "    axes.pcolormesh(s1, s2, law, cmap="),),
        ("tests/test_joint_sweep.py::test_the_joint_figure_draws_the_stored_law_with_the_systems_labels",),
    ),
    Mutant(
        "joint_figure_theta_ignored",
        "the joint figure draws the stored law of theta = 0 under any theta asked for, not refusing it",
        (("service/figures/joint.py",
          "    if theta is not None and theta != 0:\n        raise SelectionError(\"theta\"",
          "    if theta is not None and theta != theta:\n        raise SelectionError(\"theta\""),),
        ("tests/test_joint_sweep.py::test_the_joint_figure_draws_the_stored_law_with_the_systems_labels",),
    ),
    # workers/model.py
    Mutant(
        "base_none_with_P_prior",
        "the delay-free variant's base from the prediction covariance P_prior instead of P_post",
        (("workers/model.py",
          "base_none = float(np.trace(S @ W) + np.trace(Sigma @ P_post))",
          "base_none = float(np.trace(S @ W) + np.trace(Sigma @ P_prior))"),),
        ("tests/test_model.py",),
    ),
    Mutant(
        "base_with_P_prior",
        "base (one-step delay) from P_prior instead of P_post",
        (("workers/model.py",
          "base = float(np.trace(S @ W) + np.trace(M @ P_post) + np.trace(Sigma @ W))",
          "base = float(np.trace(S @ W) + np.trace(M @ P_prior) + np.trace(Sigma @ W))"),),
        ("tests/test_model.py",),
    ),
    Mutant(
        "M_transposed",
        "M = A Sigma A' instead of A' Sigma A",
        (("workers/model.py",
          "M = _symmetric(A.T @ Sigma @ A)",
          "M = _symmetric(A @ Sigma @ A.T)"),),
        ("tests/test_model.py",),
    ),
    Mutant(
        "Sigma_without_G",
        "Sigma = L'L instead of L'GL",
        (("workers/model.py",
          "Sigma = _symmetric(L.T @ G @ L)",
          "Sigma = _symmetric(L.T @ L)"),),
        ("tests/test_model.py",),
    ),
    Mutant(
        "rank_test_failure_unnamed",
        "a failed SVD in a rank test escapes without naming the matrix",
        (("workers/model.py", "    except np.linalg.LinAlgError as error:\n        raise PlantError(name,",
          "    except ZeroDivisionError as error:\n        raise PlantError(name,"),),
        ("tests/test_model.py",),
    ),
    # workers/monte_carlo/best.py
    Mutant(
        "first_renewal_block_back_at_16384",
        "the voi law's renewal estimate starts with a block of 16,384 cycles, whatever its budget",
        (("workers/monte_carlo/best.py", "    size = _first_block(budget, length)\n    while sums[0] < budget:",
          "    size = BLOCK\n    while sums[0] < budget:"),),
        ("tests/test_tiny.py::test_the_voi_law_simulates_at_most_its_budget_and_its_se_is_that_of_the_steps",),
    ),
    Mutant(
        "lossy_first_renewal_block_back_at_16384",
        "on a lossy link the voi law's renewal estimate starts with a block of 16,384 cycles",
        (("workers/monte_carlo/best.py", "    size = _first_block(budget, length)\n    while simulated < budget:",
          "    size = BLOCK\n    while simulated < budget:"),),
        ("tests/test_tiny.py::test_the_voi_law_simulates_at_most_its_budget_and_its_se_is_that_of_the_steps",),
    ),
    Mutant(
        "threshold_batch_in_blocks_of_16384",
        "the threshold laws' batch of renewal cycles runs in blocks of 16,384 excursions",
        (("workers/monte_carlo/best.py", "    size = _first_block(budget)\n", "    size = BLOCK\n"),),
        ("tests/test_tiny.py::test_the_threshold_laws_and_the_time_domain_simulate_at_most_their_budget",),
    ),
    # workers/monte_carlo/excursions.py
    Mutant(
        "loss_left_out_of_renewal_cycle_end",
        "renewal ends a lossy cycle at every attempt, delivered or not",
        (("workers/monte_carlo/excursions.py",
          "            arrived = (1 - loss) * tried\n",
          "            arrived = tried\n"),),
        ("tests/test_loss.py",),
    ),
    # workers/monte_carlo/loop.py
    Mutant(
        "closed_loop_regulation_without_1_minus_delta",
        "closed_loop's regulation sums e'We at every step, deliveries included",
        (("workers/monte_carlo/loop.py",
          "regulation += np.where(delivered, 0.0, quadratic_form)",
          "regulation += quadratic_form"),),
        ("tests/test_cost_split_direct.py",),
    ),
    # workers/monte_carlo/time_domain.py
    Mutant(
        "loss_rate_counts_deliveries",
        "the time domain's rate counts delivered attempts, not attempts",
        (("workers/monte_carlo/time_domain.py",
          "sends += delta\n        delivered = delta if lost is None else delta & ~lost[:, k]\n",
          "delivered = delta if lost is None else delta & ~lost[:, k]\n        sends += delivered\n"),),
        ("tests/test_loss.py",),
    ),
    Mutant(
        "voi_lossless_solved_at_the_lossy_theta",
        "the time domain resolves voi_lossless as if the link were lossless (theta, not theta / (1 - loss))",
        (("workers/monte_carlo/time_domain.py",
          "law = resolve(policy, theta, problem.loss)",
          "law = resolve(policy, theta)"),),
        ("tests/test_loss.py",),
    ),
    # workers/problem.py
    Mutant(
        "numerics_import_storage",
        "a numerics module imports the storage layer, an arrow running back up",
        (("workers/problem.py", "from workers.model import Model, _check_delay\n",
          "from workers.model import Model, _check_delay\nfrom storage.names import LOSS  # noqa: F401\n"),),
        ("tests/test_docs.py::test_the_import_directions_are_the_development_pages",),
    ),
    Mutant(
        "lossy_tail_lyapunov_transposed",
        "the lossy tail solves H = loss (W + AHA') for H = loss (W + A'HA): the same on a diagonal A, "
        "the always-send regulation nearly doubled on a non-normal one",
        (("workers/problem.py", "solve_discrete_lyapunov(math.sqrt(loss) * A.T, loss * weight)",
          "solve_discrete_lyapunov(math.sqrt(loss) * A, loss * weight)"),),
        ("tests/test_channel.py::test_always_send_regulation_on_a_non_normal_plant_is_the_series_and_the_simulation",),
    ),
    # workers/settings.py
    Mutant(
        "cell_problem_without_the_loss",
        "a sweep's cells solve the lossless problem whatever their system's loss",
        (("workers/settings.py",
          "return Problem(model, theta, self.delay, self.losses[system])",
          "return Problem(model, theta, self.delay)"),),
        ("tests/test_lossy_sweep.py::test_each_cell_solves_its_systems_loss",),
    ),
    # workers/tasks.py
    Mutant(
        "cancel_does_not_reach_a_cell",
        "a cell in flight is not watched: a cancelled sweep's long cell runs to its end, holding its worker",
        (("workers/tasks.py", "            with watching(watch):\n                values, error = _attempted(settings, compute)",
          "            with watching(None):\n                values, error = _attempted(settings, compute)"),),
        ("tests/test_cancel.py",),
    ),
    Mutant(
        "psi_opt_without_base",
        "the dataset's Psi_opt is J_opt, without base",
        (("workers/tasks.py", '"Psi_opt": base + solution.J', '"Psi_opt": solution.J'),),
        ("tests/test_dataset_meaning.py",),
    ),
    Mutant(
        "cl_psi_se_holds_the_std",
        "the dataset's cl_psi_se is the standard deviation over trials",
        (("workers/tasks.py",
          'loop_fields["cl_psi_se"][p] = loop.psi, loop.psi_se',
          'loop_fields["cl_psi_se"][p] = loop.psi, loop.psi_std'),),
        ("tests/test_dataset_meaning.py",),
    ),
    # workers/value_iteration/rules.py
    Mutant(
        "five_states_accepted",
        "a plant whose estimation error moves in 5 dimensions is accepted",
        (("workers/value_iteration/rules.py", "MAX_REACHABLE_DIM = 4\n", "MAX_REACHABLE_DIM = 5\n"),),
        ("tests/test_status.py",),
    ),
    Mutant(
        "max_points_off_the_docs",
        "a 4-D automatic grid may have 2.5 million nodes, not the 2,000,000 of the method page",
        (("workers/value_iteration/rules.py", "MAX_POINTS = {1: 20_001, 2: 250_000, 3: 250_000, 4: 2_000_000}",
          "MAX_POINTS = {1: 20_001, 2: 250_000, 3: 250_000, 4: 2_500_000}"),),
        ("tests/test_docs.py::test_the_method_pages_grid_table_is_the_solvers_rules",),
    ),
    Mutant(
        "lossy_box_grown_to_the_lossless_edge_mass",
        "with losses the box grows until the edge mass is 1e-3 of J/theta, as if the tail were not exact",
        (("workers/value_iteration/rules.py", "_EDGE_TOLERANCE_TAIL = 1e-2", "_EDGE_TOLERANCE_TAIL = 1e-3"),),
        ("tests/test_loss.py::test_a_lossy_solve_grows_its_box_no_more_than_a_lossless_one",),
    ),
    Mutant(
        "three_d_resolved_by_two_nodes_per_inradius",
        "RESOLVE[3] back to 2 nodes per inradius of the no-send region (a singular 3-D noise claims resolved, 6.6e-4 off)",
        (("workers/value_iteration/rules.py",
          "RESOLVE = {1: 5, 2: 3, 3: 3.5, 4: 3}",
          "RESOLVE = {1: 5, 2: 3, 3: 2, 4: 3}"),),
        ("tests/test_four_states.py::test_a_3_state_plant_with_one_output_and_a_narrow_region_says_it_is_not_resolved",),
    ),
    Mutant(
        "three_d_region_resolved_by_one_node_per_inradius",
        "REGION_RESOLVE at 1 node per inradius of the no-send region (7e-5 off on a region about a node across)",
        (("workers/value_iteration/rules.py", "REGION_RESOLVE = 2", "REGION_RESOLVE = 1"),),
        ("tests/test_four_states.py::test_a_3_state_no_send_region_about_a_node_across_is_refined_to_2_nodes_per_inradius",),
    ),
    Mutant(
        "three_d_region_kink_on_any_grid",
        "the kink's region quadrature on grids of any spacing (coarsened to fit: J* above theta)",
        (("workers/value_iteration/rules.py", "_REGION_SPACING = 0.7", "_REGION_SPACING = 1e9"),),
        ("tests/test_random_plants.py::test_a_3_state_plant_on_a_grid_coarsened_to_fit_costs_less_than_sending_always",),
    ),
    Mutant(
        "three_d_kink_along_the_axes",
        "the 3-D kink corrected along the grid's axes, not over the no-send region (erratic in the spacing)",
        (("workers/value_iteration/rules.py", "REGION_KINK_DIMS = (3,)", "REGION_KINK_DIMS = ()"),),
        ("tests/test_four_states.py::test_the_3_d_kink_over_the_no_send_region_converges_as_the_spacing_shrinks",),
    ),
    Mutant(
        "three_d_kink_weights_made_once",
        "the kink's region weights made at the first recomputation only, whatever the span since",
        (("workers/value_iteration/rules.py", "_KINK_REFRESH = 1e3", "_KINK_REFRESH = 1e300"),),
        ("tests/test_four_states.py::"
         "test_the_3_d_kink_weights_of_an_earlier_iterate_of_the_law_leave_j_where_fresh_ones_put_it",),
    ),
    Mutant(
        "three_d_kink_two_gauss_points",
        "the kink's quadrature of the no-send region with 2 Gauss points a cut cell's axis, not 3",
        (("workers/value_iteration/rules.py", "_KINK_GAUSS = 3", "_KINK_GAUSS = 2"),),
        ("tests/test_four_states.py::test_the_3_d_kink_over_the_no_send_region_converges_as_the_spacing_shrinks",),
    ),
    # workers/value_iteration/coordinates.py
    Mutant(
        "reachable_weight_sliced",
        "the stage weight restricted to the reachable subspace by slicing its first d rows and "
        "columns instead of projecting it on the subspace's basis",
        (("workers/value_iteration/coordinates.py",
          "self.weight = V.T @ weight @ V",
          "self.weight = weight[:d, :d]"),),
        ("tests/test_singular_noise.py",),
    ),
    Mutant(
        "reachable_noise_sliced",
        "Xi restricted to the reachable subspace by slicing instead of projecting",
        (("workers/value_iteration/coordinates.py",
          "self.Xi = V.T @ model.Xi @ V",
          "self.Xi = model.Xi[:d, :d]"),),
        ("tests/test_singular_noise.py",),
    ),
    Mutant(
        "loss_tail_left_constant",
        "with losses, h beyond the box is a constant instead of const + e'He",
        (("workers/value_iteration/coordinates.py",
          "self.tail_white = (tail + tail.T) / 2",
          "self.tail_white = 0.0 * tail"),),
        ("tests/test_loss.py",),
    ),
    Mutant(
        "loss_tail_weight_of_the_one_step_delay",
        "the quadratic tail H = loss (M + A'HA) whatever the delay (Sigma's without it)",
        (("workers/value_iteration/coordinates.py",
          "tail = self.T.T @ tail_weight(self.A, self.weight, self.loss) @ self.T",
          "tail = self.T.T @ tail_weight(self.A, V.T @ model.M @ V, self.loss) @ self.T"),),
        ("tests/test_loss.py",),
    ),
    # workers/value_iteration/grid.py
    Mutant(
        "resolving_spacing_from_largest_radius",
        "the resolving spacing taken from the largest radius of the send boundary instead of "
        "the no-send region's inradius",
        (("workers/value_iteration/grid.py",
          "inradius = float(np.min(np.linalg.norm(boundary, axis=1)))",
          "inradius = float(np.max(np.linalg.norm(boundary, axis=1)))"),),
        ("tests/test_value_iteration.py", "tests/test_dense_references.py"),
    ),
    Mutant(
        "least_grid_too_coarse",
        "the sweep file's grid check assumes a spacing coarser than the solver's coarsest",
        (("workers/value_iteration/grid.py", "    spacing = 2 * np.asarray(automatic, dtype=float)\n",
          "    spacing = 3 * np.asarray(automatic, dtype=float)\n"),),
        ("tests/test_value_iteration.py",),
    ),
    Mutant(
        "output_grid_covers_A_of_the_box_however_far",
        "the output grid covers A applied to the box even beyond the smoothing's reach (359 GB for 783 nodes)",
        (("workers/value_iteration/grid.py",
          "        reach = np.minimum(reach, half_width + np.asarray(kernel_reach))\n",
          "        reach = reach + 0 * np.asarray(kernel_reach)\n"),),
        ("tests/test_robust.py::test_an_output_grid_ends_where_the_smoothing_stops_with_the_same_J",),
    ),
    Mutant(
        "advised_theta_one_bisection_step",
        "the theta a memory refusal advises is the first guess of its bisection, not the largest that fits",
        (("workers/value_iteration/grid.py",
          "    while high / low > 1.02:\n",
          "    while high / low > 1e12:\n"),),
        ("tests/test_robust.py::test_a_refusal_for_memory_is_the_same_sentence_in_the_library_and_the_sweep_file_and_its_advice_fits",),
    ),
    Mutant(
        "max_points_kept_only_to_twice_the_automatic_spacing",
        "the automatic grid stops coarsening at twice the automatic spacing, over MAX_POINTS on a wide box",
        (("workers/value_iteration/grid.py",
          "            spacing = spacing * 1.05\n            continue\n",
          "            break\n"),),
        ("tests/test_robust.py::test_the_automatic_grid_keeps_within_MAX_POINTS_even_beyond_twice_the_automatic_spacing",),
    ),
    # workers/value_iteration/bellman.py
    Mutant(
        "scipy_signal_imported_with_the_solver",
        "workers.value_iteration imports scipy.signal at its top: every worker pays for it, a scalar cell too",
        (("workers/value_iteration/bellman.py", "from scipy import ndimage\n", "import scipy.signal\nfrom scipy import ndimage\n"),),
        ("tests/test_tiny.py::test_the_clis_run_computes_on_workers_at_normal_priority_without_scipy_signal",),
    ),
    Mutant(
        "correlated_iterations_prefilter_transposed",
        "the correlated iterations fold the prefilter's transpose into the 1-D maps instead of the prefilter",
        (("workers/value_iteration/bellman.py",
          'prefilters = [ndimage.spline_filter1d(np.eye(o), order=3, axis=0, mode="mirror")',
          'prefilters = [ndimage.spline_filter1d(np.eye(o), order=3, axis=1, mode="mirror")'),),
        ("tests/test_four_states.py::test_the_iterations_map_is_the_spline_of_the_smoothing_at_Ae_and_the_stationary_pass_its_transpose",),
    ),
    Mutant(
        "spline_read_beyond_its_output_grid",
        "a point whose Ae lies beyond an output grid that ends at the smoothing's reach is read mirrored, not at the edge",
        (("workers/value_iteration/bellman.py",
          "        positions = np.minimum(np.maximum(positions, 1.0), self._last_valid)\n",
          "\n"),),
        ("tests/test_robust.py::test_an_output_grid_ends_where_the_smoothing_stops_with_the_same_J",),
    ),
    # workers/value_iteration/kink.py
    Mutant(
        "normal_share_without_the_other_axes",
        "the normal's share of the crossed axis ignores VoI's slope along the other axes (share 1)",
        (("workers/value_iteration/kink.py",
          "return own**2 / np.where(squares > 0, squares, 1.0)",
          "return np.ones_like(own)"),),
        ("tests/test_loss.py",),
    ),
    Mutant(
        "isolated_waiting_node_left_to_the_trapezoid",
        "a waiting node whose neighbours all send keeps its dip over its whole cell (J* below theta "
        "in the always-send limit)",
        (("workers/value_iteration/kink.py",
          "delta[isolated] = v0 * (2 / (k + 2) * ball * relative - 1)",
          "delta[isolated] = 0.0"),),
        ("tests/test_robust.py::test_the_always_send_limit_gives_J_theta_exactly",),
    ),
    # workers/value_iteration/boundary.py
    Mutant(
        "eta_without_the_finer_search",
        "eta_low and eta_high from the grid edges' crossings only, without the search on the "
        "8 times finer lattice",
        (("workers/value_iteration/boundary.py",
          "candidates = np.vstack([best[None, :], points])",
          "candidates = best[None, :]"),),
        ("tests/test_value_iteration.py",),
    ),
    # workers/value_iteration/reuse.py
    Mutant(
        "warm_start_carried_across_systems",
        "a Reuse keeps the last solve when the system changes: the next system's first solve starts from "
        "another plant's law",
        (("workers/value_iteration/reuse.py", "            self._last = {}  # a warm start never crosses systems\n", ""),),
        ("tests/test_tiny.py::test_a_warm_start_never_crosses_systems",),
    ),
    # workers/value_iteration/threshold.py
    Mutant(
        "threshold_leaves_by_one_tail",
        "the threshold law's chance of leaving [-k, k] counts the upper tail only",
        (("workers/value_iteration/threshold.py", "    return ndtr(means - k) + ndtr(-k - means)\n",
          "    return ndtr(means - k)\n"),),
        ("tests/test_threshold.py::test_the_threshold_law_s_cost_and_rate_are_the_independent_renewal_reference_s",),
    ),
    Mutant(
        "threshold_kernel_without_the_mirror",
        "the renewal equations' kernel on [0, k] leaves out the mirror image's density p(-y | m)",
        (("workers/value_iteration/threshold.py", "    return (np.exp(-0.5 * near * near) + np.exp(-0.5 * far * far)) * (weights[:, None, :] * _INV_SQRT_2PI)",
          "    return np.exp(-0.5 * near * near) * (weights[:, None, :] * _INV_SQRT_2PI)"),),
        ("tests/test_threshold.py::test_the_threshold_law_s_cost_and_rate_are_the_independent_renewal_reference_s",),
    ),
    Mutant(
        "threshold_cycle_without_the_immediate_send",
        "a renewal cycle's expected length leaves out the cycles that send at once (xi beyond k)",
        (("workers/value_iteration/threshold.py", "        cycle = ends[:, 0, 0] + leave[:, q]  # E L(xi)\n", "        cycle = ends[:, 0, 0]\n"),),
        ("tests/test_threshold.py::test_the_threshold_law_s_cost_and_rate_are_the_independent_renewal_reference_s",),
    ),
    Mutant(
        "threshold_smooth_fit_without_the_stage_cost",
        "h(k-) at the boundary leaves out its own stage cost w k^2: the threshold found is not the best",
        (("workers/value_iteration/threshold.py", "        self.smooth_fit = w * ks * ks + ends[:, 1, 1]", "        self.smooth_fit = ends[:, 1, 1]"),),
        ("tests/test_threshold.py::test_the_threshold_is_the_best_symmetric_threshold",),
    ),
    Mutant(
        "threshold_bracket_without_rounding",
        "the threshold solve's bracket counts the coarser rule's difference only, not J's rounding",
        (("workers/value_iteration/threshold.py",
          "    error = abs(float(batch.J[middle] - batch.J[-1])) + _rounding(J)\n",
          "    error = abs(float(batch.J[middle] - batch.J[-1]))\n"),),
        ("tests/test_threshold.py::test_the_quadrature_converges_and_its_bracket_holds_a_four_times_finer_rule_s_J",),
    ),
    Mutant(
        "threshold_panels_never_halved",
        "a threshold solve whose bracket is wider than tol keeps its panels: it says it has not converged",
        (("workers/value_iteration/threshold.py", "_MAX_HALVINGS = 3 ", "_MAX_HALVINGS = 0 "),),
        ("tests/test_threshold.py::test_a_bracket_wider_than_tol_halves_the_panels_until_it_is_within_it",),
    ),
    Mutant(
        "threshold_taken_with_loss",
        "a lossy scalar plant is solved as the lossless threshold law",
        (("workers/value_iteration/solver.py",
          "    if method == \"auto\" and model.n == 1 and not problem.loss and points_per_dim is None",
          "    if method == \"auto\" and model.n == 1 and points_per_dim is None"),),
        ("tests/test_loss.py",),
    ),
    # workers/value_iteration/solver.py
    Mutant(
        "edge_mass_one_pass",
        "edge_mass from one step of the stationary chain instead of its fixed point",
        (("workers/value_iteration/solver.py",
          "stationary_out_mass(self.send, iterations=2 * self.iterations + 50,",
          "stationary_out_mass(self.send, iterations=1,"),),
        ("tests/test_edge_mass_simulated.py",),
    ),
    Mutant(
        "pilot_box_grows_past_memory",
        "the pilot's box grows whether or not its grid fits the memory limit",
        (("workers/value_iteration/solver.py", "            grown = _within(widths, wider, fits)",
          "            grown = wider"),),
        ("tests/test_value_iteration.py",),
    ),
    Mutant(
        "lossy_kink_correction_with_equal_shares",
        "with losses the axes' kink corrections get equal shares, not the boundary normal's",
        (("workers/value_iteration/solver.py",
          "crossings = _Crossings(voi, smoothed, op.spacing, edges=None if frozen is None else frozen[1])",
          "crossings = _Crossings(voi, smoothed, None if loss else op.spacing, edges=None if frozen is None else frozen[1])"),),
        ("tests/test_loss.py::test_lossy_2d_J_at_the_automatic_grid_is_within_1e4_of_a_fine_grid",),
    ),
    Mutant(
        "rate_from_the_stationary_pass",
        "Solution.rate from the stationary pass (whole cells without loss), not the corrected quadrature",
        (("workers/value_iteration/solver.py",
          "loss=problem.loss, rate=rate, regulation=truncation.J - theta * rate,",
          "loss=problem.loss, rate=truncation.rate, regulation=truncation.J - theta * truncation.rate,"),),
        ("tests/test_rates.py::test_a_1_d_rate_and_regulation_are_within_1e4_of_the_renewal_reference",),
    ),
    Mutant(
        "channel_price_on_the_stationary_pass_rates",
        "the channel's root finder on the stationary pass's rates (Solution.rate from whole cells)",
        (("workers/value_iteration/solver.py",
          "loss=problem.loss, rate=rate, regulation=truncation.J - theta * rate,",
          "loss=problem.loss, rate=truncation.rate, regulation=truncation.J - theta * truncation.rate,"),),
        ("tests/test_rates.py::test_the_channels_price_meets_the_budget_on_refined_rates",),
    ),
    Mutant(
        "rate_jump_at_the_cubics_roots",
        "the attempt rate's jump along the axes placed at the roots of VoI's cubic through the nodes, not at "
        "the solver's boundary points (the spline VoI's roots)",
        (("workers/value_iteration/kink.py",
          "        if roots is not None:\n            x = low + _root_fractions(",
          "        if False:\n            x = low + _root_fractions("),),
        ("tests/test_rates.py::test_in_2_d_the_rate_places_its_jump_at_the_spline_boundary",),
    ),
    Mutant(
        "rate_without_the_waiting_weights",
        "the attempt rate's jump corrected along the grid's axes where every axis is smoothed, not by the "
        "no-send region's quadrature (region._waiting_weights)",
        (("workers/value_iteration/solver.py",
          "_RATE_RTOL, max_iter, truncation.boundary,\n                               truncation.voi_at)",
          "_RATE_RTOL, max_iter, truncation.boundary)"),),
        ("tests/test_rates.py::test_an_isotropic_rate_is_within_1e4_of_the_radial_reference",),
    ),
    Mutant(
        "one_d_adjoint_counts_the_centre_twice",
        "the 1-D operator's transpose (the stationary pass) lands the centre node's mass twice, mirrored onto itself",
        (("workers/value_iteration/bellman.py", "        landing[-1] /= 2\n", ""),),
        ("tests/test_value_iteration.py::test_the_1d_operator_is_one_matrix_the_smoothing_then_the_interpolation",),
    ),
    Mutant(
        "one_d_matrix_not_folded",
        "the 1-D operator's one matrix takes the first half of the nodes' columns without their mirror images'",
        (("workers/value_iteration/bellman.py",
          "    result[..., :half - 1] += matrix[..., nodes - 1:half - 1:-1]\n", ""),),
        ("tests/test_value_iteration.py::test_the_1d_operator_is_one_matrix_the_smoothing_then_the_interpolation",),
    ),
    Mutant(
        "one_d_stationary_centre_counted_twice",
        "the 1-D stationary law solved directly counts the centre node's mass twice in what restarts",
        (("workers/value_iteration/bellman.py", "        counted[-1] = 1.0\n", ""),),
        ("tests/test_value_iteration.py::test_the_1d_stationary_law_solved_directly_is_the_chain_s_fixed_point",),
    ),
    Mutant(
        "one_d_interpolation_off_by_a_node",
        "the 1-D interpolation's 4 weights a node read the spline coefficients one node over",
        (("workers/value_iteration/bellman.py",
          "            half = sum(weight * coefficients[self._base + k] for k, weight in enumerate(self._weights))",
          "            half = sum(weight * coefficients[self._base + k + 1] for k, weight in enumerate(self._weights))"),),
        ("tests/test_value_iteration.py::test_the_1d_operator_is_one_matrix_the_smoothing_then_the_interpolation",),
    ),
    Mutant(
        "axis_map_half_columns_not_reversed",
        "the axis map's other half of columns is its filtered half mirrored in the nodes only, not in the outputs too",
        (("workers/value_iteration/bellman.py", "            self.dense = np.concatenate([left, left[::-1, nodes - 1 - half::-1]], axis=1)",
          "            self.dense = np.concatenate([left, left[:, nodes - 1 - half::-1]], axis=1)"),),
        ("tests/test_value_iteration.py::test_axis_map_is_the_trapezoid_rule_then_the_spline_prefilter",),
    ),
    Mutant(
        "one_d_memory_as_the_sparse_grid",
        "memory_estimate counts a 1-D grid's sparse interpolation and transposed matrix, which it no longer has",
        (("workers/value_iteration/grid.py", "        if d == 1 and blocks is None and k * out <= _DENSE_ENTRIES",
          "        if False and k * out <= _DENSE_ENTRIES"),),
        ("tests/test_value_iteration.py::test_memory_estimate_bounds_what_the_solver_allocates",),
    ),
    Mutant(
        "one_d_boundary_from_the_edges",
        "the 1-D send boundary sought by false position from the edges' linear roots, not from the nodes' cubic",
        (("workers/value_iteration/boundary.py", "_cubic_root(voi, left).tolist() if voi.size >= 4 else",
          "_cubic_root(voi, left).tolist() if False else"),),
        ("tests/test_value_iteration.py::test_the_1d_boundary_starts_from_the_cubic_through_the_nodes",),
    ),
    Mutant(
        "one_d_voi_at_a_point_without_the_tail",
        "the 1-D VoI at one point leaves out the loss's quadratic tail of E h",
        (("workers/value_iteration/boundary.py", "            expected += tail[0] * moved * moved + tail[1]",
          "            expected += 0.0"),),
        ("tests/test_value_iteration.py::test_the_1d_voi_at_a_point_is_the_spline_s_voi",),
    ),
    Mutant(
        "one_d_crossings_without_isolated_nodes",
        "the 1-D kink's crossings see no isolated waiting node (their edges corrected as kinks, not the "
        "node's region integrated)",
        (("workers/value_iteration/kink.py",
          "        isolated = [node for node in crossed if node - 1 in crossed and voi[node] < 0]",
          "        isolated = []"),),
        ("tests/test_value_iteration.py::test_the_1d_crossings_are_the_lattice_s_bit_for_bit",),
    ),
    Mutant(
        "one_d_crossings_resolved_by_slope_alone",
        "the 1-D kink's crossings corrected whatever the curvature (unresolved kinks too)",
        (("workers/value_iteration/kink.py",
          "            resolved = abs(curvature) <= _KINK_RESOLVED * abs(slope) if edges is None else left in edges",
          "            resolved = True if edges is None else left in edges"),),
        ("tests/test_value_iteration.py::test_the_1d_crossings_are_the_lattice_s_bit_for_bit",),
    ),
    Mutant(
        "one_by_one_eigenvalue_absolute",
        "a 1 x 1 matrix's eigenvalue taken as its entry's absolute value",
        (("workers/value_iteration/coordinates.py", "        return matrix[0].copy(), np.ones((1, 1))",
          "        return np.abs(matrix[0]), np.ones((1, 1))"),),
        ("tests/test_value_iteration.py::test_a_1_by_1_eigendecomposition_is_lapack_s_bit_for_bit",),
    ),
    Mutant(
        "one_d_cut_cells_wait_on_the_wrong_side",
        "in 1-D a cut cell given its root waits on its sending node's side of it",
        (("workers/value_iteration/region.py", "        before = waiting[corner[:, 0]]\n",
          "        before = ~waiting[corner[:, 0]]\n"),),
        ("tests/test_value_iteration.py::test_the_1d_rate_takes_the_boundary_points_as_its_cut_cells_roots",),
    ),
    Mutant(
        "waiting_weights_of_cubic_b_splines",
        "the no-send region's quadrature on cubic B-splines, not quintic",
        (("workers/value_iteration/rules.py", "_WAITING_ORDER = 5", "_WAITING_ORDER = 3"),),
        ("tests/test_rates.py::test_the_waiting_weights_integrate_a_normal_density_over_a_ball",),
    ),
    Mutant(
        "gmres_on_any_grid",
        "a fixed law's chains solved by GMRES on a grid whose memory limit holds it only without GMRES's vectors",
        (("workers/value_iteration/bellman.py",
          "        self.krylov = memory_estimate(self.shape, self.out_shape, self.spacing, **layout) <= max_memory",
          "        self.krylov = True"),),
        ("tests/test_value_iteration.py::test_a_grid_that_fits_only_without_gmres_vectors_steps_its_chains_within_"
         "that_estimate",),
    ),
    Mutant(
        "memory_judged_beyond_max_points",
        "a first box's memory judged at twice the automatic spacing, on a grid over MAX_POINTS the solver never makes",
        (("workers/value_iteration/grid.py",
          "    while not _within_budget(coordinates, widths, spacing):",
          "    while False:"),),
        ("tests/test_four_states.py::test_a_first_box_over_MAX_POINTS_is_judged_for_memory_on_the_grid_that_"
         "MAX_POINTS_makes",),
    ),
    Mutant(
        "direct_rate_share_of_the_wrong_sign",
        "the 1-D rate's equations with the waiting share's correction taken from the sending side's weight",
        (("workers/value_iteration/solver.py",
          "    linear = np.vstack([(1.0 - sends + share)[:, None] * moved + (sends - share)[:, None] * sending,",
          "    linear = np.vstack([(1.0 - sends - share)[:, None] * moved + (sends + share)[:, None] * sending,"),),
        ("tests/test_rates.py::test_the_1_d_rate_solved_directly_is_the_fixed_point_of_the_rate_iteration",),
    ),
    Mutant(
        "known_roots_parts_swapped",
        "in 1-D each cut cell integrated over its sending part, not its waiting part",
        (("workers/value_iteration/region.py",
          "        low, length = np.where(before, 0.0, root), np.where(before, root, 1.0 - root)",
          "        low, length = np.where(before, root, 0.0), np.where(before, 1.0 - root, root)"),),
        ("tests/test_rates.py::test_the_1_d_waiting_weights_on_known_roots_are_those_of_the_root_search",),
    ),
    Mutant(
        "fine_pilot_box_cut",
        "a 1-D pilot on the automatic spacing at a loose tol cut to its stationary extent, so another grid is solved",
        (("workers/value_iteration/solver.py",
          "        if not fine_pilot:  # a fine pilot, taken for the final grid, keeps its box",
          "        if True:"),),
        ("tests/test_value_iteration.py::test_a_1_d_solve_at_a_loose_tol_is_one_grid_within_half_the_tol_of_the_default",),
    ),
    Mutant(
        "mirrored_cut_cells_not_reflected",
        "the no-send region's quadrature on half of a mirrored region's cut cells, the other half not reflected in",
        (("workers/value_iteration/region.py",
          "    m = m + (padded + padded[(slice(None, None, -1),) * d] if mirrored else padded)",
          "    m = m + padded"),),
        ("tests/test_rates.py::test_the_waiting_weights_of_a_region_mirrored_through_the_centre_are_those_of_all_"
         "its_cut_cells",),
    ),
    Mutant(
        "any_region_taken_as_mirrored",
        "the no-send region's cut cells taken for mirrored pairs without looking, a region off the centre too",
        (("workers/value_iteration/region.py",
          "    mirrored = roots is None and _is_mirrored(corner, corners.shape)",
          "    mirrored = roots is None and len(corner) % 2 == 0"),),
        ("tests/test_rates.py::test_the_waiting_weights_of_a_region_mirrored_through_the_centre_are_those_of_all_"
         "its_cut_cells",),
    ),
    Mutant(
        "secant_step_taken_from_any_size",
        "a line's root search ends after any secant step, not one below _ROOT_STEP",
        (("workers/value_iteration/rules.py", "_ROOT_STEP = 1e-5", "_ROOT_STEP = 1.0"),),
        ("tests/test_rates.py::test_a_lines_root_search_ended_by_a_small_secant_step_finds_the_roots_evaluated_to_"
         "the_end",),
    ),
    Mutant(
        "waiting_weights_at_the_box_faces",
        "the no-send region's quadrature kept at the box's faces, whose cut of the region its spline does not see",
        (("workers/value_iteration/solver.py",
          "np.where(_within_the_faces(voi.shape), weights - (voi < 0), 0.0)",
          "weights - (voi < 0)"),),
        ("tests/test_rates.py::test_the_rate_on_a_narrow_box_counts_the_sends_beyond_it_as_simulated",),
    ),
    Mutant(
        "rate_without_the_jump_correction",
        "the attempt rate's value iteration without the correction of its jump at the send boundary",
        (("workers/value_iteration/solver.py",
          "Tv += correction(moved - sending)",
          "pass  # no correction of the jump"),),
        ("tests/test_rates.py::test_a_1_d_rate_and_regulation_are_within_1e4_of_the_renewal_reference",),
    ),
    Mutant(
        "regulation_opt_with_the_lossless_rate",
        "a lossy cell's regulation_opt computed from the lossless law's rate (voi_lossless's, at theta / (1 - loss)), "
        "its rate_opt the lossy one",
        (("workers/tasks.py",
          '"rate_opt": solution.rate, "regulation_opt": solution.regulation,',
          '"rate_opt": solution.rate,\n        "regulation_opt": solution.J - problem.theta * (lossless or _solved(problem.lossless(), settings)).rate,'),),
        ("tests/test_rates.py::test_a_lossy_cells_stored_rate_and_regulation_are_its_own_law_s",),
    ),
    Mutant(
        "fixed_point_by_plain_iteration",
        "a fixed law's chain (the attempt rate, the stationary law) iterated step by step, not solved by GMRES",
        (("workers/value_iteration/fixed_point.py",
          "        change, _ = scipy.sparse.linalg.gmres(system, image - base, rtol=0.0, atol=atol,\n"
          "                                              restart=max(1, min(_KRYLOV, max_calls - calls - 1)), maxiter=1)",
          "        change = image - base"),),
        ("tests/test_rates.py::test_a_slowly_mixing_laws_rate_and_stationary_law_take_a_few_dozen_maps",),
    ),
    Mutant(
        "pilot_as_final_asked_again",
        "the pilot solved as the final grid is asked again, once dropped, whether it is the next round's grid",
        (("workers/value_iteration/solver.py", "        final = False\n        if taken:", "        if taken:"),),
        ("tests/test_random_plants.py::test_a_pilot_solved_as_the_final_grid_whose_box_is_then_cut_is_not_taken_for_it",),
    ),
    Mutant(
        "rate_drops_the_mass_beyond_the_box",
        "the attempt rate does not count the steps beyond the box (where the law sends)",
        (("workers/value_iteration/solver.py",
          "return np.append(Tv.ravel(), 1.0 + keep * restart + loss * v_out)",
          "return np.append(Tv.ravel(), keep * restart + loss * v_out)"),),
        ("tests/test_rates.py::test_the_rate_on_a_narrow_box_counts_the_sends_beyond_it_as_simulated",),
    ),
    Mutant(
        "lossy_rate_is_the_lossless_one",
        "a lossy solve's attempt rate computed as if every attempt were delivered",
        (("workers/value_iteration/solver.py",
          "    loss = op.coordinates.loss\n    keep = 1.0 - loss\n    # the convolution takes h - (h_out + the tail) beyond the nodes: u has no tail",
          "    loss = 0.0\n    keep = 1.0 - loss\n    # the convolution takes h - (h_out + the tail) beyond the nodes: u has no tail"),),
        ("tests/test_rates.py::test_the_rate_on_a_narrow_box_counts_the_sends_beyond_it_as_simulated",),
    ),
    Mutant(
        "four_d_kink_correction_with_equal_shares",
        "in block coordinates the axes' kink corrections get equal shares, not the boundary normal's",
        (("workers/value_iteration/solver.py",
          "crossings = _Crossings(voi, smoothed, op.spacing, edges=None if frozen is None else frozen[1])",
          "crossings = _Crossings(voi, smoothed, None if op.blocks is not None else op.spacing, edges=None if frozen is None else frozen[1])"),),
        ("tests/test_four_states.py::test_a_four_state_isotropic_plant_is_within_1e_4_of_the_radial_reference",),
    ),
    Mutant(
        "refined_spacing_kept_over_the_node_budget",
        "the finer spacing is kept on a grown box when it fits the memory, however many nodes (MAX_POINTS)",
        (("workers/value_iteration/solver.py",
          "refined if _fits(coordinates, next_widths, refined, max_memory) else affordable",
          "refined if _grid_bytes(coordinates, next_widths, refined) <= max_memory else affordable"),),
        ("tests/test_value_iteration.py::test_a_box_grown_under_the_node_budget_keeps_every_grid_within_it",),
    ),
    Mutant(
        "lossless_2_d_3_d_kink_correction_with_equal_shares",
        "without losses, in 2-D and 3-D, the axes' kink corrections get equal shares, not the boundary normal's",
        (("workers/value_iteration/solver.py",
          "crossings = _Crossings(voi, smoothed, op.spacing, edges=None if frozen is None else frozen[1])",
          "crossings = _Crossings(voi, smoothed, op.spacing if loss or op.blocks is not None else None, edges=None if frozen is None else frozen[1])"),),
        ("tests/test_four_states.py::test_a_2_or_3_state_isotropic_plant_is_within_1e_4_of_the_radial_reference",),
    ),
    Mutant(
        "kink_correction_recomputed_however_long_it_stalls",
        "the kink correction is recomputed every third iteration even when the span has stalled",
        (("workers/value_iteration/solver.py", "elif stalled >= _KINK_STALL:", "elif False:"),),
        ("tests/test_four_states.py::"
         "test_a_coarse_4_d_grid_whose_correction_stalls_without_a_cycle_in_view_converges_frozen",),
    ),
    Mutant(
        "coarse_grid_correction_cycle_not_fixed",
        "the damping of the coarse-grid correction removed: crossings corrected and not in turn, "
        "recomputation after recomputation, are decided again each time, not fixed once they cycle",
        (("workers/value_iteration/solver.py",
          "                if cycle is not None:  # corrected from now on",
          "                if False:  # corrected from now on"),),
        ("tests/test_four_states.py::test_a_coarse_4_d_grid_whose_corrected_crossings_cycle_converges_with_them_fixed",),
    ),
    Mutant(
        "waiting_weights_threads_all_from_the_first_chunk",
        "each thread of the no-send region's quadrature takes its count of chunks from the first one",
        (("workers/value_iteration/region.py",
          "        for start in starts[first:last]:",
          "        for start in starts[0:last - first]:"),),
        ("tests/test_rates.py::test_the_no_send_regions_quadrature_on_two_threads_is_the_one_threads_to_rounding",),
    ),
    Mutant(
        "rate_without_its_rounding_floor",
        "the attempt rate's iteration stops only on a bracket relative to the rate, which a rate "
        "near 0 never reaches in double precision",
        (("workers/value_iteration/solver.py",
          "        target = max(tol * abs(rate), rounding)",
          "        target = tol * max(abs(rate), 1e-300)"),),
        ("tests/test_rates.py::test_a_law_that_never_sends_in_its_box_has_rate_0_in_a_few_iterations",),
    ),
    Mutant(
        "rate_below_0_kept",
        "a rate below 0 by rounding is returned as it is",
        (("workers/value_iteration/solver.py",
          "    return max(rate, 0.0), calls, converged",
          "    return rate, calls, converged"),),
        ("tests/test_rates.py::test_a_law_that_never_sends_in_its_box_has_rate_0_in_a_few_iterations",),
    ),
    Mutant(
        "box_short_only_when_memory_capped_it",
        "an automatic box whose rounds ran out before edge_mass was negligible still says resolved",
        (("workers/value_iteration/solver.py",
          "box_short = half_width is None and not truncation.box_is_enough()",
          "box_short = capped and not truncation.box_is_enough()"),),
        ("tests/test_robust.py::test_a_box_whose_rounds_end_before_its_edge_mass_is_negligible_is_not_resolved",),
    ),
    Mutant(
        "library_refuses_with_its_pilot_s_grid",
        "solve tries its pilot instead of refusing with the least grid's figure (another figure than the sweep file's)",
        (("workers/value_iteration/solver.py",
          "    if half_width is None and _first_box_bytes(coordinates, first_box, spacing, points) > max_memory:",
          "    if False and _first_box_bytes(coordinates, first_box, spacing, points) > max_memory:"),),
        ("tests/test_robust.py::test_a_refusal_for_memory_is_the_same_sentence_in_the_library_and_the_sweep_file_and_its_advice_fits",),
    ),
    # service/errors.py
    Mutant(
        "allow_header_of_the_top_routes_only",
        "a 405 names the methods of the top-level routes only: FastAPI's included routers hide theirs (empty Allow)",
        (("service/errors.py", "            yield from _leaf_routes(included.routes)", "            yield route"),),
        ("tests/test_races.py::test_head_on_a_get_route_answers_as_get_without_a_body",),
    ),
    # service/app.py
    Mutant(
        "head_not_answered",
        "HEAD on a GET route answers 405 (FastAPI routes GET alone)",
        (("service/app.py", "    app.add_middleware(_HeadAsGet)\n", ""),),
        ("tests/test_races.py::test_head_on_a_get_route_answers_as_get_without_a_body",),
    ),
    # workers/problem.py
    Mutant(
        "no_noise_left_to_scipy",
        "W = V = 0 is refused with scipy's text about generalized Schur forms, not in the user's terms",
        (("workers/model.py", "    if not W.any() and not V.any():", "    if False:"),),
        ("tests/test_refusals.py",),
    ),
    Mutant(
        "loss_rounded_in_its_refusal",
        "`loss: 0.999999` is refused as \"1 reaches the critical drop probability\"",
        (("workers/problem.py", "{self.loss:.12g} reaches", "{self.loss:.3g} reaches"),),
        ("tests/test_refusals.py",),
    ),
)


def tree_files(root: Path = ROOT) -> list[str]:
    """The working tree's tracked and untracked (not ignored) files, relative to root."""
    listed = subprocess.run(
        ["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"],
        cwd=root, check=True, capture_output=True,
    ).stdout.decode().split("\0")
    return [name for name in listed if name and (root / name).is_file()]


def applied_to(mutant: Mutant, root: Path = ROOT, files: list[str] | None = None):
    """The form (path, old, new) that applies under root, or None when none does.

    A form applies where its old text occurs exactly once in its file; failing every
    form's own file, in the one file of the tree (this catalogue aside) that holds a
    form's old text exactly once. ``files``: the tree's files (a scratch copy has no
    git to list them).
    """
    def count(path, old):
        source = root / path
        return source.read_text(errors="replace").count(old) if source.is_file() else 0

    for path, old, new in mutant.forms:
        if count(path, old) == 1:
            return path, old, new
    names = [name for name in files or tree_files(root) if name != "tests/mutants.py"]
    for _, old, new in mutant.forms:
        holders = [name for name in names if count(name, old)]
        if len(holders) == 1 and count(holders[0], old) == 1:
            return holders[0], old, new
    return None


def scratch_copy(destination: Path) -> list[str]:
    """The working tree's tracked and untracked (not ignored) files, copied; their names."""
    names = tree_files()
    for name in names:
        target = destination / name
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, target)
    return names


def run(mutant: Mutant, tests, verbose: bool) -> tuple[str, str]:
    """('caught' or 'survived', the failing test), or ('stale', '') when it no longer applies."""
    with tempfile.TemporaryDirectory(prefix="voi-mutant-") as folder:
        scratch = Path(folder)
        target = applied_to(mutant, scratch, scratch_copy(scratch))
        if target is None:
            return "stale", ""
        path, old, new = target
        source = scratch / path
        source.write_text(source.read_text().replace(old, new))
        env = {**os.environ, "PYTHONPATH": str(scratch)}
        # -n 0: in one process (pytest-xdist reports a stop at the first failure, -x, as
        # an interruption, exit 2, not as a failure)
        command = [sys.executable, "-m", "pytest", "-x", "-q", "-rf", "-p", "no:cacheprovider", "-n", "0",
                   *tests]
        result = subprocess.run(command, cwd=scratch, env=env, capture_output=not verbose, text=True)
    if result.returncode not in (0, 1):
        tail = "" if verbose else (result.stdout or "")[-2000:] + (result.stderr or "")[-2000:]
        raise SystemExit(f"pytest could not run (exit {result.returncode}):\n{tail}")
    failed = [line.split()[1] for line in (result.stdout or "").splitlines() if line.startswith("FAILED ")]
    return ("caught" if result.returncode == 1 else "survived"), (failed[0] if failed else "")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("names", nargs="*", help="mutants to run (default: all)")
    parser.add_argument("--tests", nargs="+", help="test files to run instead of each mutant's own")
    parser.add_argument("--list", action="store_true", help="list the mutants and exit")
    parser.add_argument("--check", action="store_true", help="say where each mutant applies, run no tests")
    parser.add_argument("--verbose", action="store_true", help="show pytest's output")
    arguments = parser.parse_args(argv)
    if arguments.list:
        for mutant in MUTANTS:
            paths = " or ".join(form[0] for form in mutant.forms)
            print(f"{mutant.name}: {mutant.bug} ({paths}; {' '.join(mutant.tests)})")
        return 0
    if arguments.check:
        worst = 0
        for mutant in MUTANTS:
            where = applied_to(mutant)
            print(f"{'applies' if where else 'stale':8s} {mutant.name}  ({where[0] if where else '-'})")
            worst = worst if where else 2
        return worst
    known = {mutant.name: mutant for mutant in MUTANTS}
    unknown = [name for name in arguments.names if name not in known]
    if unknown:
        parser.error(f"unknown mutant(s): {', '.join(unknown)}; see --list")
    chosen = [known[name] for name in arguments.names] or list(MUTANTS)
    worst = 0
    for mutant in chosen:
        tests = arguments.tests or mutant.tests
        started = time.perf_counter()
        verdict, failed = run(mutant, tests, arguments.verbose)
        where = f"by {failed}" if failed else " ".join(tests)
        print(f"{verdict:8s} {mutant.name}  ({time.perf_counter() - started:.0f} s; {where})", flush=True)
        worst = max(worst, {"caught": 0, "survived": 1, "stale": 2}[verdict])
    return worst


if __name__ == "__main__":
    sys.exit(main())
