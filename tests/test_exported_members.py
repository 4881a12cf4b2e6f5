"""The public surface of ``service`` is pinned: a change to it is a decision, not an accident."""
from __future__ import annotations

import service


def test_service_exports_exactly_these_names():
    assert service.__all__ == [
        "ApiError", "Client", "Limits", "Settings", "Sweep", "SweepFailed", "SweepOutcome",
        "create_app", "run",
    ]


def test_every_exported_name_resolves_to_its_home():
    from service.app import create_app
    from service.client import ApiError, Client, Sweep, SweepFailed
    from service.config import Limits, Settings
    from service.coordinator import run
    from service.outcomes import SweepOutcome

    homes = dict(ApiError=ApiError, Client=Client, Limits=Limits, Settings=Settings, Sweep=Sweep,
                 SweepFailed=SweepFailed, SweepOutcome=SweepOutcome, create_app=create_app, run=run)
    assert sorted(homes) == sorted(service.__all__)
    for name, value in homes.items():
        assert getattr(service, name) is value, name


def test_the_documents_and_pages_import_no_dask():
    """The words of a sweep's end (``service.outcomes``) are apart from the coordinator, so
    the API's documents and pages format an error line without loading Dask."""
    import subprocess
    import sys

    code = ("import sys, service.schemas, service.routes.pages; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))")
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert loaded.stdout.strip() == "[]"
