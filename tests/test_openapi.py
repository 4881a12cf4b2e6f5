"""schemathesis over the whole OpenAPI of the app: no 5xx, no schema violation, and
every status code the app answers is documented; the same checks on the bodies beyond
the parser's bounds (tests/bad_bodies.py), as explicit cases.

The app runs in this process (``from_asgi``), with its lifespan started, on a real
embedded cluster of one worker and a real data root; tight limits keep the sweeps
that the generated bodies happen to make valid tiny.
"""
from __future__ import annotations

import tempfile

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings
from schemathesis.specs.openapi.checks import negative_data_rejection, positive_data_acceptance

from bad_bodies import BAD_BODIES
from service.app import create_app
from service.config import Settings

APP = create_app(Settings(
    data=tempfile.mkdtemp(prefix="voi-sweep-openapi-"), workers=1, max_running=1,
    max_systems=2, max_thetas=3, max_steps=10**5, max_grid_points=10**4, max_body_bytes=2**16,
    allowed_hosts=["testserver"],  # the Host of the ASGI test clients
))
# The schema as the app serves it, read without starting the lifespan (from_asgi would
# start the embedded cluster at collection, in every pytest run); the lifespan fixture
# starts it for the tests.
schema = schemathesis.openapi.from_dict(TestClient(APP).get("/openapi.json").json())
schema.app, schema.location = APP, "/openapi.json"


@pytest.fixture(scope="module", autouse=True)
def lifespan():
    with TestClient(APP):  # starts the registry, the data root and the cluster
        yield


@schema.parametrize()
@settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck))
def test_no_server_error_and_every_answer_is_documented(case):
    # A sweep file that fits the schema may still be refused (a random plant is rarely
    # stabilizable), and the path's id is a UUID that is rarely registered, so a 422 or
    # 404 for schema-valid data is right; every other check runs.
    case.call_and_validate(excluded_checks=[positive_data_acceptance, negative_data_rejection])


@pytest.fixture(scope="module")
def session():
    """schemathesis's client of the app, on the lifespan the module started: without one,
    each test starts the app's lifespan (and a cluster) again and ends it after."""
    from schemathesis.python.asgi import get_client

    return get_client(APP)


@pytest.mark.parametrize("bad", BAD_BODIES, ids=[bad.name for bad in BAD_BODIES])
def test_a_body_beyond_the_parsers_bounds_is_a_documented_422(session, bad):
    case = schema["/sweeps"]["POST"].Case(body=bad.body, media_type="application/json")
    response = case.call_and_validate(session=session,
                                      excluded_checks=[positive_data_acceptance, negative_data_rejection])
    assert response.status_code == 422
    assert {error["field"] for error in response.json()["errors"]} == {bad.field}
