"""The web pages on a real server: headless Chromium drives the forms, httpx checks the
refusals and the escaping.

Sweeps are tiny (two scalar systems, two theta values, 50 trials x 100 steps), so the
whole module runs in well under a minute. Without /usr/bin/chromium the browser tests
are skipped, unless VOI_SWEEP_REQUIRE_BROWSER=1 (as in CI), which makes them fail.
"""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import uuid
from html import unescape
from pathlib import Path

import httpx
import pytest

from server import Server
from service.coordinator import template_for
from storage import DataRoot, Registry, ZarrStore
from test_api import finished
from waiting import allow, wait_for
from service.sweepfile import load_spec
from workers.tasks import cells_task, system_task

CHROMIUM = Path(os.environ.get("VOI_SWEEP_CHROMIUM", "/usr/bin/chromium"))
"""The browser the browser tests drive (VOI_SWEEP_CHROMIUM: another path to it)."""
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
TOKEN = "s3cret-token"
BODY_LIMIT = 8192
KINDS = ("value", "thresholds", "costs", "tradeoff", "excess", "frontier")


def tiny_sweep(name: str = "page", systems: int = 2, thetas=(0.5, 2.0)) -> dict:
    return {
        "name": name,
        "systems": [{"label": f"s{i}", "A": 1.1 + 0.1 * i, "B": 1, "C": 1, "W": 1, "V": 1,
                     "Q": 1, "R": 1} for i in range(systems)],
        "theta": list(thetas),
        "monte_carlo": {"trials": 50, "horizon": 100, "parameters": 10, "seed": 3},
    }


def asymmetric_sweep() -> dict:
    """The paper's plant with a W that is not symmetric."""
    document = tiny_sweep("asymmetric", systems=1)
    document["systems"][0].update(A=[[1.3, 0], [0, -1.1]], B=[[0.1], [0.1]], C=[[1, 0], [0, 1]],
                                  W=[[0.001, 0.0005], [0, 0.001]], V=[[0.001, 0], [0, 0.001]],
                                  Q=[[1, 0], [0, 1]], R=[[1]])
    return document


def submit(http: httpx.Client, document: dict) -> str:
    response = http.post("/sweeps", json=document)
    assert response.status_code == 202, response.text
    return response.json()["id"]


def failed_sweep(server: Server, reason: str) -> str:
    """A sweep that failed with ``reason`` after two of its three cells, kept in the server's
    registry and store as the coordinator leaves one: the finished cells computed by the
    task layer, an error for the failed one."""
    document = tiny_sweep("failed", systems=1, thetas=(0.5, 1.0, 2.0))
    spec = load_spec(document)
    settings = spec.settings()
    root = DataRoot(server.data)
    registry = Registry(root.registry_path)
    record = registry.add(document, total=3)
    registry.set_status(record.id, "failed")  # at once: the server never runs it
    store = ZarrStore(root.store_path(record.id))
    store.create(template_for(spec, settings))
    system = system_task(settings, 0, spec.plants()[0])
    store.write_system(0, system.values)
    store.write_cells([(o.system, o.theta, o.values) for o in cells_task(settings, system, [0, 1])])
    registry.set_progress(record.id, done=2, failed=1)
    registry.add_error(record.id, {"system": "s0", "theta": 2.0, "error": "RuntimeError: broken"})
    registry.add_error(record.id, {"error": reason})
    return str(record.id)


def cancelled_sweeps(server: Server, count: int) -> None:
    """``count`` sweeps in the server's registry, cancelled before they ran."""
    registry = Registry(DataRoot(server.data).registry_path)
    for number in range(count):
        record = registry.add(tiny_sweep(f"listed {number}"), total=4)
        registry.set_status(record.id, "cancelled")


def assert_html(response: httpx.Response, status: int) -> str:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith("text/html")
    return response.text


def faults_of(html: str) -> list[str]:
    block = re.search(r'<div class="faults" id="faults".*?</div>', html, re.S)
    return [unescape(item) for item in re.findall(r"<li>(.*?)</li>", block.group(0), re.S)] if block else []


def textarea_of(html: str) -> str:
    # the HTML parser drops the one newline right after the opening tag
    text = re.search(r'<textarea id="sweep"[^>]*>\n(.*?)</textarea>', html, re.S).group(1)
    return unescape(text)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    with Server(tmp_path_factory.mktemp("pages") / "data",
                env={"VOI_SWEEP_MAX_BODY_BYTES": str(BODY_LIMIT)}) as running:
        yield running


@pytest.fixture(scope="module")
def secured(tmp_path_factory):
    with Server(tmp_path_factory.mktemp("pages-token") / "data",
                env={"VOI_SWEEP_TOKEN": TOKEN}) as running:
        yield running


@pytest.fixture(scope="module")
def http(server):
    with httpx.Client(base_url=server.url, timeout=allow(3)) as client:
        yield client


@pytest.fixture(scope="module")
def browser():
    reason = None
    if not CHROMIUM.exists():
        reason = f"Chromium not found at {CHROMIUM} (apt-get install chromium)"
    else:
        try:
            from playwright.sync_api import sync_playwright
        except ImportError as error:
            reason = f"playwright is not installed ({error})"
    if reason is not None:
        if os.environ.get("VOI_SWEEP_REQUIRE_BROWSER") == "1":
            pytest.fail(f"browser tests required (VOI_SWEEP_REQUIRE_BROWSER=1) but {reason}")
        pytest.skip(f"browser tests skipped: {reason}")  # counted at the run's end (tests/conftest.py)
    from playwright.sync_api import expect

    expect.set_options(timeout=allow(6) * 1000)  # ms
    with sync_playwright() as playwright:
        chromium = playwright.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        yield chromium
        chromium.close()


@pytest.fixture
def context(browser):
    context = browser.new_context(viewport={"width": 1280, "height": 900})
    context.set_default_timeout(allow(6) * 1000)  # ms
    yield context
    context.close()


@pytest.fixture
def page(context):
    return context.new_page()


# --- in the browser ---------------------------------------------------------------------

def test_submitting_the_form_lands_on_a_sweep_page_that_follows_the_sweep_to_its_end(server, page):
    from playwright.sync_api import expect

    page.goto(server.url + "/")
    assert '"name": "paper example"' in page.input_value("#sweep")  # the paper's example
    page.fill("#sweep", json.dumps(tiny_sweep("browser")))
    with page.expect_navigation() as landing:
        page.click("form.submit button[type=submit]")
    assert landing.value.status == 200
    assert re.fullmatch(rf"{re.escape(server.url)}/sweeps/[0-9a-f-]{{36}}/page", page.url)
    first = page.inner_text("#status")
    assert first in ("queued", "running"), "the sweep ended before its page showed it running"

    # the page's script follows the sweep, then reloads it for the final results
    expect(page.locator("#status")).to_have_text("succeeded")
    expect(page.locator("#progress-text")).to_have_text("4/4")
    assert page.eval_on_selector("#progress", "bar => [bar.value, bar.max]") == [4, 4]
    page.wait_for_function("[...document.images].every(image => image.complete)")
    images = page.evaluate(
        "[...document.images].map(image => [new URL(image.src).pathname, image.naturalWidth])")
    sweep_id = page.url.split("/")[-2]
    assert sorted(path for path, _ in images) == sorted(
        f"/sweeps/{sweep_id}/plots/{kind}.png" for kind in KINDS)
    assert all(width > 0 for _, width in images), images
    expect(page.locator("figure[data-state=drawn]")).to_have_count(len(KINDS))
    expect(page.locator("figure .placeholder").first).to_be_hidden()
    # the table first, then the figures, each at its own size (its text is sized for
    # that), smaller only to fit the page
    assert page.locator("#table").bounding_box()["y"] < page.locator("#figures").bounding_box()["y"]
    room = page.eval_on_selector(".figures", "box => box.clientWidth")
    shown = page.evaluate("[...document.images].map(image => [image.width, image.naturalWidth])")
    assert all(width == natural or room - 40 < width < natural for width, natural in shown), (room, shown)
    rows = page.locator("#summary tbody tr")
    assert rows.count() == 4  # two systems x two theta values
    assert [rows.nth(i).locator("td").nth(0).inner_text() for i in range(4)] == ["s0", "s0", "s1", "s1"]
    assert "—" not in page.inner_text("#summary tbody")
    assert f'xr.open_zarr("{server.url}/sweeps/{sweep_id}/zarr", zarr_format=3, consolidated=True)' \
        in page.inner_text("#data")
    assert page.locator("#cancel").count() == 0


def test_the_index_shows_each_sweeps_progress_live(server, http, page):
    from playwright.sync_api import expect

    sweep_id = submit(http, tiny_sweep("listed"))
    page.goto(server.url + "/")
    row = page.locator(f"tr[data-id='{sweep_id}']")
    assert row.locator("td").nth(0).inner_text() == "listed"
    assert row.locator("[data-field=status]").inner_text() in ("queued", "running")
    # no reload: the rows follow GET /sweeps
    expect(row.locator("[data-field=status]")).to_have_text("succeeded")
    expect(row.locator("[data-field=count]")).to_have_text("4/4")
    assert row.locator("progress").evaluate("bar => [bar.value, bar.max]") == [4, 4]


def test_each_figure_shows_a_placeholder_until_it_is_drawn(server, http, page):
    from playwright.sync_api import expect

    sweep_id = submit(http, tiny_sweep("placeholders", systems=1))
    assert finished(http, sweep_id)["status"] == "succeeded"
    held = []
    page.route("**/plots/*.png", held.append)  # the figures are drawing: nothing comes yet
    page.goto(f"{server.url}/sweeps/{sweep_id}/page", wait_until="domcontentloaded")
    for kind in KINDS:
        placeholder = page.locator(f"#figure-{kind} .placeholder")
        expect(placeholder).to_be_visible()
        assert placeholder.inner_text() == f"Drawing the {kind} figure…"
        assert placeholder.bounding_box()["height"] > 300  # room kept for the figure
    assert page.locator("figure[data-state=drawing]").count() == len(KINDS)

    def all_held():
        page.wait_for_timeout(50)  # playwright hands over the routes while it waits
        return len(held) == len(KINDS)

    wait_for(all_held, "every figure's request", interval=0)
    for route in held:
        if route.request.url.split("/")[-1].startswith("excess"):
            route.fulfill(status=422, content_type="application/problem+json", body="{}")
        else:
            route.continue_()
    expect(page.locator("figure[data-state=drawn]")).to_have_count(len(KINDS) - 1)
    for kind in KINDS:
        if kind != "excess":
            expect(page.locator(f"#figure-{kind} .placeholder")).to_be_hidden()
    expect(page.locator("#figure-excess")).to_have_attribute("data-state", "failed")
    expect(page.locator("#figure-excess .placeholder")).to_have_text(
        "This figure could not be drawn: open it for the reason.")


def test_a_failed_sweep_shows_failed_its_reason_and_the_cells_that_finished(server, page):
    from playwright.sync_api import expect

    reason = "1 of 3 cells failed: RuntimeError: broken (1)"
    sweep_id = failed_sweep(server, reason)
    page.goto(f"{server.url}/sweeps/{sweep_id}/page")
    expect(page.locator("#status")).to_have_text("failed")
    notice = page.locator("#reason")
    expect(notice).to_be_visible()
    assert "This sweep failed." in notice.inner_text() and reason in notice.inner_text()
    assert "2 of 3 cells finished" in notice.inner_text()
    # above the table, which shows the finished cells and a dash for the others
    assert notice.bounding_box()["y"] < page.locator("#table").bounding_box()["y"]
    rows = page.locator("#summary tbody tr")
    done = [rows.nth(i).get_attribute("class") != "pending" for i in range(rows.count())]
    assert done == [True, True, False]
    for i, row_done in enumerate(done):
        J = rows.nth(i).locator("td").nth(2).inner_text()
        assert (J != "—") == row_done
    expect(page.locator("figure[data-state=drawn]")).to_have_count(len(KINDS))
    errors = page.locator("#errors li").all_inner_texts()
    assert errors == ["system s0, θ = 2: RuntimeError: broken"]
    assert reason not in page.inner_text("#errors")  # said once, at the top


def test_the_index_lists_systems_and_durations_beside_a_form_no_list_pushes_away(server, http, browser):
    sweep_id = submit(http, tiny_sweep("durations"))
    finished(http, sweep_id)
    cancelled_sweeps(server, 40)
    context = browser.new_context(viewport={"width": 1400, "height": 900})
    try:
        page = context.new_page()
        page.goto(server.url + "/")
        row = page.locator(f"tr[data-id='{sweep_id}']")
        assert row.locator("[data-field=systems]").inner_text() == "2"
        assert re.fullmatch(r"\d+\.\d s", row.locator("[data-field=seconds]").inner_text())
        assert page.locator("#sweeps tbody tr").count() > 40
        form = page.locator("#submit").bounding_box()
        assert form["y"] < 200 and page.locator("#sweep").bounding_box()["y"] < 900  # in view
        # the list scrolls in its own box, under its header
        assert page.eval_on_selector(".list-box", "box => box.scrollHeight > box.clientHeight")
    finally:
        context.close()


def test_the_cancel_button_cancels_a_running_sweep(server, http, page):
    from playwright.sync_api import expect

    # long enough that it cannot end before the click (one cell per task: the cancel
    # leaves at most the cell in flight to finish)
    document = tiny_sweep("cancelled", systems=4, thetas=(0.5, 1.0, 2.0, 4.0))
    document["monte_carlo"].update(trials=2000, horizon=1000)
    sweep_id = submit(http, document)
    page.goto(f"{server.url}/sweeps/{sweep_id}/page")
    page.click("#cancel button")
    expect(page.locator("#status")).to_have_text("cancelled")
    assert http.get(f"/sweeps/{sweep_id}").json()["status"] == "cancelled"


def test_a_refused_sweep_file_is_shown_again_with_its_field_error_beside_it(server, page):
    text = json.dumps(asymmetric_sweep(), indent=1)
    page.goto(server.url + "/")
    page.fill("#sweep", text)
    with page.expect_navigation() as refusal:
        page.click("form.submit button[type=submit]")
    assert refusal.value.status == 422
    assert "systems[0].W: not symmetric" in page.locator("#faults li").all_inner_texts()
    assert page.input_value("#sweep") == text
    # beside the text area, not somewhere else on the page
    assert page.locator("form.submit #faults").count() == 1


def test_with_a_token_the_login_form_lets_the_right_token_in_and_refuses_a_wrong_one(secured, context):
    from playwright.sync_api import expect

    page = context.new_page()
    answer = page.goto(secured.url + "/")
    assert answer.status == 401
    assert page.locator("#sweep").count() == 0
    page.fill("#token", "not the token")
    with page.expect_navigation() as refused:
        page.click("form.login button")
    assert refused.value.status == 401
    expect(page.locator("#login-error")).to_be_visible()
    assert context.cookies() == []

    page.fill("#token", TOKEN)
    with page.expect_navigation() as accepted:
        page.click("form.login button")
    assert accepted.value.status == 200 and page.url == secured.url + "/"
    assert page.locator("#sweep").count() == 1
    [cookie] = context.cookies()
    assert cookie["httpOnly"] and cookie["sameSite"] == "Strict"
    assert page.evaluate("document.cookie") == ""  # out of the scripts' reach
    # the page's scripts reach the JSON routes with it
    assert page.evaluate("fetch('/sweeps').then(response => response.status)") == 200

    page.goto(secured.url + "/logout")
    assert page.locator("#token").count() == 1
    assert context.cookies() == []
    assert page.evaluate("fetch('/sweeps').then(response => response.status)") == 401


# --- over plain HTTP --------------------------------------------------------------------

def test_an_unknown_sweep_gets_a_404_page(http):
    html = assert_html(http.get(f"/sweeps/{uuid.uuid4()}/page"), 404)
    assert "No such sweep" in html


@pytest.mark.parametrize("sweep_id", ["not-a-uuid", "1234", "{00000000-0000-0000-0000-000000000000}",
                                      "%3Cimg%20src%3Dx%20onerror%3Dalert(1)%3E"])
def test_a_sweep_id_that_is_no_uuid_gets_a_404_page(http, sweep_id):
    html = assert_html(http.get(f"/sweeps/{sweep_id}/page"), 404)
    assert "not a sweep id" in html
    assert "<img src=x" not in html


def test_names_labels_and_errors_are_shown_escaped(http):
    document = tiny_sweep("<script>alert(1)</script>", systems=1, thetas=(1.0,))
    document["systems"][0]["label"] = "<b>s0</b>"
    sweep_id = submit(http, document)
    finished(http, sweep_id)
    for html in (assert_html(http.get("/"), 200), assert_html(http.get(f"/sweeps/{sweep_id}/page"), 200)):
        assert "<script>alert(1)" not in html and "&lt;script&gt;alert(1)&lt;/script&gt;" in html
    page = http.get(f"/sweeps/{sweep_id}/page").text
    assert "<b>s0</b>" not in page and "&lt;b&gt;s0&lt;/b&gt;" in page

    refused = dict(document, systems=[dict(document["systems"][0], W=-1)])
    html = assert_html(http.post("/submit", data={"sweep": json.dumps(refused)}), 422)
    assert "<script>alert(1)" not in html
    assert textarea_of(html) == json.dumps(refused)


def test_invalid_json_is_refused_with_its_reason_and_the_text_kept(http):
    html = assert_html(http.post("/submit", data={"sweep": '{"systems": [<b>'}), 422)
    [fault] = faults_of(html)
    assert fault.startswith("not valid JSON")
    assert textarea_of(html) == '{"systems": [<b>'
    assert "[<b>" not in html


def test_an_empty_form_is_refused(http):
    html = assert_html(http.post("/submit", data={"sweep": "  "}), 422)
    assert faults_of(html) == ["empty: paste a sweep file or choose one"]


def test_without_chromium_the_run_ends_with_one_line_counting_the_browser_tests_skipped(tmp_path):
    """A skip is one letter among the dots: without Chromium (and without
    VOI_SWEEP_REQUIRE_BROWSER=1) the run says at its end how many browser tests it skipped
    and why; with it set, they fail instead, and the line is not there."""
    (tmp_path / "test_needs_a_browser.py").write_text(
        "from test_pages import browser  # noqa: F401\n"
        "def test_one(browser):\n    pass\n"
        "def test_two(browser):\n    pass\n"
        "def test_plain():\n    pass\n")
    missing = tmp_path / "no-chromium"
    env = {**os.environ, "VOI_SWEEP_CHROMIUM": str(missing), "PYTHONPATH": os.pathsep.join(sys.path)}
    env.pop("VOI_SWEEP_REQUIRE_BROWSER", None)
    # tests/conftest.py as a plugin: its hooks, outside this checkout's configuration
    command = [sys.executable, "-m", "pytest", "-p", "conftest", "-p", "no:cacheprovider", "-o", "addopts=",
               "--rootdir", str(tmp_path), str(tmp_path)]
    quiet = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=allow(60))
    assert quiet.returncode == 0, quiet.stdout + quiet.stderr
    lines = quiet.stdout.splitlines()
    assert f"2 browser tests skipped: Chromium not found at {missing} (apt-get install chromium)" in lines, lines
    assert "1 passed, 2 skipped" in lines[-1]
    required = subprocess.run(command, cwd=tmp_path, env={**env, "VOI_SWEEP_REQUIRE_BROWSER": "1"},
                              capture_output=True, text=True, timeout=allow(60))
    assert required.returncode == 1 and "2 errors" in required.stdout.splitlines()[-1], required.stdout
    assert not any(line.startswith("2 browser tests skipped") for line in required.stdout.splitlines())


def test_an_uploaded_file_is_submitted_like_the_text(http):
    answer = http.post("/submit", files={"upload": ("sweep.json", json.dumps(asymmetric_sweep()).encode(),
                                                    "application/json")})
    html = assert_html(answer, 422)
    assert "systems[0].W: not symmetric" in faults_of(html)


@pytest.mark.parametrize("size", [BODY_LIMIT + 1, 10 * BODY_LIMIT])
def test_a_sweep_file_over_the_body_limit_is_refused_with_the_limit(http, size):
    before = http.get("/sweeps").json()["total"]
    text = '{"name": "' + "x" * size + '"}'
    html = assert_html(http.post("/submit", data={"sweep": text}), 413)
    [fault] = faults_of(html)
    assert f"over the limit of {BODY_LIMIT}" in fault and "VOI_SWEEP_MAX_BODY_BYTES" in fault
    assert http.get("/sweeps").json()["total"] == before


def test_a_form_posted_from_another_site_is_refused(http):
    before = http.get("/sweeps").json()["total"]
    for headers in ({"Origin": "http://evil.example"}, {"Sec-Fetch-Site": "cross-site"}):
        answer = http.post("/submit", data={"sweep": json.dumps(tiny_sweep())}, headers=headers)
        assert_html(answer, 403)
    assert http.get("/sweeps").json()["total"] == before


def test_a_form_from_a_sibling_site_is_refused_and_one_from_this_origin_or_typed_is_taken(http, secured):
    """Sec-Fetch-Site: same-site is another origin of the same site (a sibling subdomain),
    which could post with the user's cookie: refused on every form that changes state,
    the login's too. same-origin and none (typed, bookmarked) are taken."""
    before = http.get("/sweeps").json()["total"]
    sibling = {"Sec-Fetch-Site": "same-site"}
    assert_html(http.post("/submit", data={"sweep": json.dumps(tiny_sweep("sibling"))}, headers=sibling), 403)
    assert http.get("/sweeps").json()["total"] == before
    sweep_id = submit(http, tiny_sweep("sibling-cancel", thetas=(0.5, 1.0, 2.0, 4.0)))
    assert_html(http.post(f"/sweeps/{sweep_id}/page/cancel", headers=sibling), 403)
    assert http.get(f"/sweeps/{sweep_id}").json()["status"] != "cancelled"
    assert http.post(f"/sweeps/{sweep_id}/page/cancel", headers={"Sec-Fetch-Site": "same-origin"}).status_code == 303
    assert http.get(f"/sweeps/{sweep_id}").json()["status"] == "cancelled"
    for site in ("same-origin", "none"):
        answer = http.post("/submit", data={"sweep": json.dumps(tiny_sweep(f"from-{site}"))},
                           headers={"Sec-Fetch-Site": site})
        assert answer.status_code == 303, answer.text
        http.delete(answer.headers["location"].removesuffix("/page"))  # cancelled: it need not run
    with httpx.Client(base_url=secured.url, timeout=allow(3)) as anonymous:
        refused = anonymous.post("/login", data={"token": TOKEN}, headers=sibling)
        assert_html(refused, 403)
        assert "set-cookie" not in refused.headers
        taken = anonymous.post("/login", data={"token": TOKEN}, headers={"Sec-Fetch-Site": "same-origin"})
        assert taken.status_code == 303 and "set-cookie" in taken.headers


def test_cancelling_from_the_page_without_javascript(http):
    sweep_id = submit(http, tiny_sweep("cancel-form", thetas=(0.5, 1.0, 2.0, 4.0)))
    answer = http.post(f"/sweeps/{sweep_id}/page/cancel")
    assert answer.status_code == 303 and answer.headers["location"] == f"/sweeps/{sweep_id}/page"
    assert http.get(f"/sweeps/{sweep_id}").json()["status"] == "cancelled"
    html = assert_html(http.post(f"/sweeps/{sweep_id}/page/cancel"), 409)
    assert "already ended" in html


def test_with_a_token_every_page_asks_for_it_and_the_cookie_is_httponly_and_strict(secured):
    with httpx.Client(base_url=secured.url, timeout=allow(3)) as anonymous:
        for path in ("/", f"/sweeps/{uuid.uuid4()}/page"):
            html = assert_html(anonymous.get(path), 401)
            assert 'name="token"' in html and 'id="sweep"' not in html
        assert_html(anonymous.post("/submit", data={"sweep": json.dumps(tiny_sweep())}), 401)
        with httpx.Client(base_url=secured.url, timeout=allow(3),
                          cookies={"voi_sweep_session": TOKEN}) as forged:  # the token is no session
            assert_html(forged.get("/"), 401)
        assert_html(anonymous.post("/login", data={"token": TOKEN[:-1]}), 401)
        assert "set-cookie" not in anonymous.post("/login", data={"token": ""}).headers

        accepted = anonymous.post("/login", data={"token": TOKEN, "next": "//evil.example/"})
        assert accepted.status_code == 303 and accepted.headers["location"] == "/"
        cookie = accepted.headers["set-cookie"].lower()
        assert "httponly" in cookie and "samesite=strict" in cookie
        assert_html(anonymous.get("/"), 200)

        assert anonymous.get("/logout").status_code == 303
        assert_html(anonymous.get("/"), 401)
