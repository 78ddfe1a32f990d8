"""The dashboard's pages (TestClient, both databases): each renders for its tenant, is not found
for another and sends a signed-out browser to sign in; the fits page filters, sorts and pages;
cancel and delete need the page's CSRF token and show refusals as a message; numbers are
formatted. The browser's view of it: test_dashboard_browser.py."""

import html
import re

import pytest
from fastapi.testclient import TestClient

from app import fit_queue
from app.dashboard.formatting import duration, lengths, number
from tests.service.conftest import BOTH_DATABASES
from worker.main import run_worker

DARE = {"layer": "dare", "learn": ["A_bar", "B_bar"], "iterations": 4}


def sign_in(client: TestClient, headers: dict) -> str:
    """Sign the client's browser in with the key of `headers`; the CSRF token its pages' forms
    carry from then on."""
    csrf = client.get("/").cookies["rlqr_csrf"]
    key = headers["Authorization"].removeprefix("Bearer ")
    assert client.post("/login", data={"key": key, "csrf": csrf}, follow_redirects=False).status_code == 303
    return form_token(client.get("/").text)


def form_token(page: str) -> str:
    """The CSRF token the page's forms carry."""
    return re.search(r'name="csrf" value="([^"]+)"', page).group(1)


def browser(client: TestClient) -> TestClient:
    """Another browser on the same app (cookies of its own)."""
    return TestClient(client.app)


def a_dataset(client, headers, payload, name="expert") -> str:
    response = client.post("/v1/datasets", json=payload | {"name": name}, headers=headers)
    assert response.status_code == 201
    return response.json()["id"]


def a_fit(client, headers, dataset, **spec) -> str:
    response = client.post("/v1/fits", json=DARE | {"dataset_id": dataset} | spec, headers=headers)
    assert response.status_code == 202, response.text
    return response.json()["id"]


def next_page(page: str) -> str:
    """The page's link to the next page."""
    return html.unescape(re.search(r'href="([^"]+)" rel="next"', page).group(1))


def text_of(page: str) -> str:
    """The page's text without its tags, spaces collapsed."""
    return re.sub(r"\s+", " ", html.unescape(re.sub(r"<[^>]+>", " ", page)))


@pytest.fixture
def tracked(client, alice, settings, expert_payload):
    """Alice's dataset with ground truth, a named and tagged fit on it, and a sweep over two
    seeds as a batch, all run by a worker."""
    dataset = a_dataset(client, alice, expert_payload, name="pendulum demos")
    fit = a_fit(
        client, alice, dataset, name="first try", tags=["baseline", "dare"], notes="lr as in the paper"
    )
    body = {
        "name": "seed sweep",
        "tags": ["sweep"],
        "spec": DARE | {"dataset_id": dataset},
        "sweep": {"seed": [1, 2]},
    }
    batch = client.post("/v1/batches", json=body, headers=alice).json()
    run_worker(settings, once=True)
    return {"dataset": dataset, "fit": fit, "batch": batch["id"], "batch_fits": batch["fit_ids"]}


def test_dashboard_forms_refuse_cross_site_requests(client, alice):
    key = alice["Authorization"].removeprefix("Bearer ")
    forged = client.post("/login", data={"key": key})  # no page was loaded: no token
    assert forged.status_code == 403 and forged.json()["errors"][0]["field"] == "csrf"
    page = client.get("/")
    csrf = page.cookies["rlqr_csrf"]
    assert f'value="{csrf}"' in page.text
    assert client.post("/login", data={"key": key, "csrf": "guessed"}).status_code == 403
    signed_in = client.post("/login", data={"key": key, "csrf": csrf}, follow_redirects=False)
    assert signed_in.status_code == 303 and "rlqr_session" in signed_in.cookies
    assert client.post("/logout", data={}, follow_redirects=False).status_code == 403
    assert "Sign out" in client.get("/").text  # the forged sign-out changed nothing
    # Signed in, the token is the session's: a CSRF cookie and a form field that agree (as one
    # who can set the browser's cookies could make them) do not pass, nor the one from before.
    client.cookies.set("rlqr_csrf", "planted")
    assert client.post("/logout", data={"csrf": "planted"}, follow_redirects=False).status_code == 403
    assert client.post("/logout", data={"csrf": csrf}, follow_redirects=False).status_code == 403
    token = form_token(client.get("/").text)
    assert token != csrf and token != "planted"
    assert client.post("/logout", data={"csrf": token}, follow_redirects=False).status_code == 303
    assert 'id="login"' in client.get("/").text


def test_every_page_renders_for_its_tenant(client, alice, tracked):
    sign_in(client, alice)
    fits_page = client.get("/")
    assert fits_page.status_code == 200
    listed = text_of(fits_page.text)
    assert "first try" in listed and "baseline" in listed and "pendulum demos" in listed
    assert f'href="/fits/{tracked["fit"]}"' in fits_page.text
    # Which gain to deploy, and whether there is anything to know, on the listing too.
    assert "<th>recommended</th><th>warnings</th>" in fits_page.text
    tracked_row = re.search(
        rf'<tr>\s*<td><a href="/fits/{tracked["fit"]}".*?</tr>', fits_page.text, re.S
    ).group(0)
    recommended = client.get(f"/v1/fits/{tracked['fit']}/controller", headers=alice).json()["robustness"]
    assert f'<td class="recommended">{recommended["recommended"].replace("_", " ")}</td>' in tracked_row
    assert f'href="/datasets/{tracked["dataset"]}"' in fits_page.text
    assert f'href="/batches/{tracked["batch"]}"' in fits_page.text

    datasets = client.get("/datasets")
    assert datasets.status_code == 200 and datasets.headers["content-type"].startswith("text/html")
    row = text_of(re.search(r"<tr>\s*<td><a href=\"/datasets/.*?</tr>", datasets.text, re.S).group(0))
    # name, n, m, trajectories, lengths, ground truth, its fits' count
    assert re.search(r"pendulum demos .* 2 1 16 16 × 10 steps yes 3 ", row), row

    dataset = client.get(f"/datasets/{tracked['dataset']}")
    assert dataset.status_code == 200
    assert 'id="ground-truth"' in dataset.text and "first try" in dataset.text

    listed_batches = text_of(client.get("/batches").text)
    assert "seed sweep" in listed_batches and "sweep" in listed_batches and "succeeded 2" in listed_batches

    batch = client.get(f"/batches/{tracked['batch']}")
    assert batch.status_code == 200
    comparison = re.search(r'<table id="comparison".*?</tbody>', batch.text, re.S).group(0)
    assert '<th class="swept">seed</th>' in comparison
    assert all(f"/fits/{fit_id}" in comparison for fit_id in tracked["batch_fits"])
    assert comparison.count('id="best"') == 1 and "★" in comparison
    assert 'id="batch-plot"' in batch.text
    assert client.get(f"/batches/{tracked['batch']}?best_by=nonsense").status_code == 422
    by_radius = client.get(f"/batches/{tracked['batch']}?best_by=spectral_radius")
    assert 'value="spectral_radius" selected' in by_radius.text

    fit = client.get(f"/fits/{tracked['fit']}")
    assert fit.status_code == 200
    page = text_of(fit.text)
    assert "first try" in page and "baseline" in page and "lr as in the paper" in page
    for field in (
        "optimizer.lr",
        "learn",
        "validation_fraction",
        "created",
        "started",
        "finished",
        "duration",
    ):
        assert field in page
    assert f'href="/datasets/{tracked["dataset"]}"' in fit.text
    elements = ("gain", "expert-gain", "gain-error", "candidates", "recommended", "recommendation", "costs")
    for element in (*elements, "spread", "spec", "timings"):
        assert f'id="{element}"' in fit.text, element
    # The gain to deploy comes before the learned gain's figures on the fit's own model.
    assert fit.text.index('id="recommendation"') < fit.text.index('id="gain"') < fit.text.index('id="costs"')
    for kind in ("model_errors", "response", "poles"):
        assert f'src="/fits/{tracked["fit"]}/plots/{kind}.png"' in fit.text
    batch_fit = client.get(f"/fits/{tracked['batch_fits'][0]}")
    assert f'href="/batches/{tracked["batch"]}"' in batch_fit.text

    images = [f"/fits/{tracked['fit']}/plot.png", f"/batches/{tracked['batch']}/plots/losses.png"]
    images += [
        f"/fits/{tracked['fit']}/plots/{kind}.png" for kind in ("losses", "model_errors", "response", "poles")
    ]
    for path in images:
        image = client.get(path)
        assert image.status_code == 200 and image.content.startswith(b"\x89PNG"), path
    assert client.get(f"/fits/{tracked['fit']}/plots/nonsense.png").status_code == 404


def test_numbers_are_formatted(client, alice, tracked):
    controller = client.get(f"/v1/fits/{tracked['fit']}/controller", headers=alice).json()
    sign_in(client, alice)
    page = client.get(f"/fits/{tracked['fit']}").text
    gain = re.search(r'<table class="matrix" id="gain">.*?</table>', page, re.S).group(0)
    cells = re.findall(r"<td>(.*?)</td>", gain)
    assert cells == [number(x) for row in controller["K"] for x in row]
    assert all(len(cell.lstrip("-").replace(".", "").split("e")[0]) <= 5 for cell in cells)  # 4 digits
    assert repr(controller["K"][0][0]) not in page  # not the raw float
    assert number(controller["spectral_radius"]) in page

    assert number(0.000012345678) == "1.235e-5" and number(123456.7) == "1.235e5"
    assert number(0.1234567) == "0.1235" and number(-2.0) == "-2" and number(0.0) == "0"
    assert number(None) == "–" and number(12) == "12" and number(float("inf")) == "∞"
    assert duration(3.21) == "3.2 s" and duration(125) == "2 min 05 s" and duration(7300) == "2 h 01 min"
    assert lengths([10, 10]) == "2 × 10 steps" and lengths([5, 15]) == "5–15 steps (mean 10.0)"


def test_another_tenants_pages_are_not_found_and_signed_out_pages_ask_to_sign_in(client, alice, bob, tracked):
    pages = [
        f"/fits/{tracked['fit']}",
        f"/datasets/{tracked['dataset']}",
        f"/batches/{tracked['batch']}",
    ]
    images = [
        f"/fits/{tracked['fit']}/plot.png",
        f"/fits/{tracked['fit']}/plots/poles.png",
        f"/fits/{tracked['fit']}/events",
        f"/batches/{tracked['batch']}/plots/losses.png",
    ]
    for path in ["/datasets", "/batches", *pages]:
        response = client.get(path, follow_redirects=False)
        assert response.status_code == 303 and response.headers["location"] == "/", path
    for path in images:
        assert client.get(path).status_code == 401, path

    with browser(client) as other:
        sign_in(other, bob)
        for path in pages:
            response = other.get(path)
            assert response.status_code == 404 and response.headers["content-type"].startswith("text/html")
            assert "Sign out" in response.text  # a page of the dashboard, not a raw JSON error
        for path in images:
            assert other.get(path).status_code == 404, path
        listed = other.get("/").text + other.get("/datasets").text + other.get("/batches").text
        assert "first try" not in listed and "pendulum demos" not in listed and "seed sweep" not in listed
        assert "No fits" in listed and "No datasets" in listed and "No batches" in listed
        csrf = form_token(other.get("/").text)
        for action in ("cancel", "delete"):
            refused = other.post(f"/fits/{tracked['fit']}/{action}", data={"csrf": csrf})
            assert refused.status_code == 404
        assert other.post(f"/batches/{tracked['batch']}/cancel", data={"csrf": csrf}).status_code == 404
    assert client.get(f"/v1/fits/{tracked['fit']}", headers=alice).status_code == 200


def test_the_fits_page_filters_sorts_and_pages(client, alice, settings, expert_payload):
    first = a_dataset(client, alice, expert_payload, name="first data")
    second = a_dataset(client, alice, expert_payload, name="second data")
    ran = a_fit(client, alice, first, name="b ran", tags=["keep", "x"])
    run_worker(settings, once=True)
    queued = a_fit(client, alice, second, name="a queued", tags=["keep"])
    lmi = a_fit(client, alice, second, name="c lmi", layer="lmi", learn=["A_bar"])
    sign_in(client, alice)

    def listed(query: str) -> list[str]:
        page = client.get("/" + query)
        assert page.status_code == 200, page.text
        return re.findall(r'<a href="/fits/(fit_\w+)" title=', page.text)

    assert listed("") == [lmi, queued, ran]  # newest first
    assert listed("?sort=created_at") == [ran, queued, lmi]
    assert listed("?sort=name") == [queued, ran, lmi]
    assert listed("?state=succeeded") == [ran]
    assert listed("?state=queued&sort=name") == [queued, lmi]
    assert listed("?layer=lmi") == [lmi]
    assert listed("?tags=keep") == [queued, ran]
    assert listed("?tags=keep,+x") == [ran]
    assert listed(f"?dataset_id={second}") == [lmi, queued]
    assert listed("?filter=train_loss+>+0") == [ran]
    assert listed("?filter=spec.layer+%3D+lmi") == [lmi]
    assert listed("?state=") == [lmi, queued, ran]  # an empty menu choice is no filter

    page = client.get(f"/?dataset_id={second}&state=queued")
    assert (
        f'<option value="{second}" selected>' in page.text and '<option value="queued" selected>' in page.text
    )

    one = client.get("/?page_size=2&sort=name")
    assert re.findall(r'<a href="/fits/(fit_\w+)" title=', one.text) == [queued, ran]
    following = next_page(one.text)
    assert "sort=name" in following and "page_token=" in following
    two = client.get(following)
    assert re.findall(r'<a href="/fits/(fit_\w+)" title=', two.text) == [lmi]
    assert 'rel="next"' not in two.text and 'rel="first"' in two.text and "fits 3–3" in two.text

    for query in ("?sort=nonsense", "?filter=bogus", "?state=sleeping", "?layer=pid", "?page_token=xyz"):
        refused = client.get("/" + query)
        assert refused.status_code == 422 and refused.headers["content-type"].startswith("text/html"), query
        assert 'id="error"' in refused.text, query

    datasets = client.get("/datasets?page_size=1")
    assert "second data" in datasets.text and "first data" not in datasets.text  # newest first
    assert "first data" in client.get(next_page(datasets.text)).text
    batches = client.get("/batches?sort=bogus")
    assert batches.status_code == 422 and 'id="error"' in batches.text


def test_cancel_and_delete_need_the_page_token_and_show_refusals(client, alice, database, expert_payload):
    dataset = a_dataset(client, alice, expert_payload)
    waiting, running = a_fit(client, alice, dataset), a_fit(client, alice, dataset)
    with database.session() as session:  # claimed, never run: stays running
        assert fit_queue.claim(session, "a worker that never reports", lease_seconds=600).id == waiting
    running, waiting = waiting, running
    csrf = sign_in(client, alice)
    page = client.get(f"/fits/{waiting}").text
    assert f'action="/fits/{waiting}/cancel"' in page and f'action="/fits/{waiting}/delete"' in page
    assert 'id="delete"' not in client.get(f"/fits/{running}").text  # running: cancel it first

    assert client.post(f"/fits/{waiting}/cancel", data={}).status_code == 403
    assert client.post(f"/fits/{waiting}/cancel", data={"csrf": "forged"}).status_code == 403
    assert client.get(f"/v1/fits/{waiting}", headers=alice).json()["state"] == "queued"
    cancelled = client.post(f"/fits/{waiting}/cancel", data={"csrf": csrf}, follow_redirects=False)
    assert cancelled.status_code == 303 and cancelled.headers["location"] == f"/fits/{waiting}"
    assert client.get(f"/v1/fits/{waiting}", headers=alice).json()["state"] == "cancelled"
    again = client.post(f"/fits/{waiting}/cancel", data={"csrf": csrf})
    assert again.status_code == 409 and "Not cancelled" in again.text and 'id="message"' in again.text

    refused = client.post(f"/fits/{running}/delete", data={"csrf": csrf})
    assert refused.status_code == 409 and "cancel it first" in refused.text
    assert client.post(f"/fits/{waiting}/delete", data={}).status_code == 403
    deleted = client.post(f"/fits/{waiting}/delete", data={"csrf": csrf}, follow_redirects=False)
    assert deleted.status_code == 303 and deleted.headers["location"] == "/"
    assert client.get(f"/v1/fits/{waiting}", headers=alice).status_code == 404
    assert client.get(f"/fits/{waiting}").status_code == 404

    batch = client.post(
        "/v1/batches", json={"spec": DARE | {"dataset_id": dataset}, "sweep": {"seed": [1, 2]}}, headers=alice
    ).json()
    assert 'id="cancel"' in client.get(f"/batches/{batch['id']}").text
    assert client.post(f"/batches/{batch['id']}/cancel", data={}).status_code == 403
    done = client.post(f"/batches/{batch['id']}/cancel", data={"csrf": csrf}, follow_redirects=False)
    assert done.status_code == 303 and done.headers["location"] == f"/batches/{batch['id']}"
    after = client.get(f"/batches/{batch['id']}").text
    assert "cancelled 2" in text_of(after) and 'id="cancel"' not in after


def test_the_dashboard_streams_a_fits_events_to_its_session(client, alice, settings, expert_payload):
    fit = a_fit(client, alice, a_dataset(client, alice, expert_payload))
    sign_in(client, alice)
    assert 'data-active="1"' in client.get(f"/fits/{fit}").text  # the script follows it
    run_worker(settings, once=True)
    with client.stream("GET", f"/fits/{fit}/events") as stream:
        assert stream.headers["content-type"].startswith("text/event-stream")
        events = "".join(stream.iter_text())
    assert events.startswith("retry: 2000\n\nevent: progress")
    assert 'event: end\ndata: {"state": "succeeded"' in events
    assert 'data-active=""' in client.get(f"/fits/{fit}").text


def test_assets_are_served_by_the_app_and_pages_run_no_inline_code(client, alice, tracked):
    script = client.get("/static/dashboard.js")
    assert script.status_code == 200 and script.headers["content-type"].startswith("text/javascript")
    assert "EventSource" in script.text
    style = client.get("/static/dashboard.css")
    assert style.status_code == 200 and style.headers["content-type"].startswith("text/css")
    for path in ("/static/missing.js", "/static/..%2Fmain.py", "/static/dashboard.py"):
        assert client.get(path).status_code == 404, path
    sign_in(client, alice)
    for path in ("/", "/datasets", "/batches", f"/batches/{tracked['batch']}", f"/fits/{tracked['fit']}"):
        page = client.get(path)
        policy = page.headers["content-security-policy"]
        assert "default-src 'self'" in policy and "unsafe-inline" not in policy
        assert re.findall(r"<script[^>]*>", page.text) == ['<script src="/static/dashboard.js" defer>']
        assert not re.search(r"<[^>]*\s(style|on[a-z]+)=", page.text) and "<style" not in page.text


@BOTH_DATABASES
def test_a_nul_character_in_any_query_value_is_refused_on_every_page(client, alice, tracked):
    """PostgreSQL's text holds no NUL: a page's filters with one are a 422, not a 500."""
    sign_in(client, alice)
    for path in ("/?tags=%00", "/?tags=a&dataset_id=%00", "/batches?tags=%00", "/datasets?page_token=%00"):
        response = client.get(path)
        assert response.status_code == 422, (path, response.text)
        assert "NUL" in response.json()["detail"]
