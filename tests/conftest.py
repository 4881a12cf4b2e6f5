import os
import sys
from pathlib import Path

import pytest

# One BLAS thread per process: the machine has two cores and the tests start workers.
for variable in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(variable, "1")

# The shared test plants live beside the tests.
sys.path.insert(0, str(Path(__file__).parent))

from waiting import slowdown  # noqa: E402


# Seconds each of the longest modules takes on this machine (pytest --durations=0, one
# process). The default run shares the modules among two pytest-xdist workers, a module
# at a time, in collection order: the longest go first, so that none is left to finish
# alone at the end.
MODULE_SECONDS = {
    "test_sweep.py": 85, "test_drills.py": 53, "test_cli.py": 42, "test_scale.py": 40, "test_api.py": 35,
    "test_pages.py": 30, "test_object_store.py": 60, "test_four_states.py": 60, "test_client.py": 26,
    "test_value_iteration.py": 25, "test_channel_sweep.py": 25, "test_mixed.py": 25,
    "test_four_states_product.py": 25, "test_parametric.py": 18, "test_openapi.py": 15,
    "test_reads.py": 15, "test_channel.py": 15, "test_cancel.py": 30, "test_races.py": 30,
    # measured at a load of 14 on 2 cores (156 s and 179 s), scaled to a quiet machine
    "test_joint.py": 30, "test_joint_sweep.py": 35,
}


def pytest_collection_modifyitems(items):
    """The longest modules first; one node id per schemathesis item.

    pytest 9 builds an item's id from its original name and its parametrization, and
    schemathesis passes neither, so its items of one test (``test[GET /health]``, ...)
    share one id; pytest-xdist schedules by id and would run one of them.
    """
    for item in items:
        name, original = item.name, getattr(item, "originalname", item.name)
        if name != original and item.nodeid.endswith(f"::{original}"):
            item._id = item._id.with_params(name[len(original) + 1:-1])
    items.sort(key=lambda item: -MODULE_SECONDS.get(item.path.name, 0))  # stable: in-module order kept


@pytest.hookimpl(hookwrapper=True, tryfirst=True)
def pytest_runtest_protocol(item, nextitem):
    """pytest-timeout's hang guard (``--timeout``, or a test's own mark) times the load per
    core when the test starts, like every wait in the tests (tests/waiting.py): at a load of
    28 on 2 cores, a 20 s test took 540 s.

    A wrapper of this conftest runs before pytest-timeout's, which reads the closest mark.
    """
    marker = item.get_closest_marker("timeout")
    seconds = marker.args[0] if marker is not None and marker.args else item.config.getoption("timeout")
    if seconds:
        item.add_marker(pytest.mark.timeout(seconds * slowdown()), append=False)
    yield


BROWSER_SKIPPED = "browser tests skipped: "
"""How the browser fixture (tests/test_pages.py) begins its reason to skip."""


def pytest_terminal_summary(terminalreporter):
    """The browser tests skipped, counted in one line at the end of the run, with the
    reason (Chromium missing, VOI_SWEEP_REQUIRE_BROWSER unset): among the dots, a skip is
    one letter."""
    reasons = []
    for report in terminalreporter.stats.get("skipped", []):
        longrepr = report.longrepr
        message = str(longrepr[2] if isinstance(longrepr, tuple) else longrepr).removeprefix("Skipped: ")
        if message.startswith(BROWSER_SKIPPED):
            reasons.append(message[len(BROWSER_SKIPPED):])
    if reasons:
        count = len(reasons)
        terminalreporter.write_line(f"{count} browser test{'s' if count != 1 else ''} skipped: {reasons[0]}",
                                    yellow=True)
