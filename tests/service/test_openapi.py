"""The OpenAPI document: current in openapi.yaml, valid, and true to what the service does
(app/api/openapi.py); the docs pages that show it, served with their assets (no CDN)."""

import re
import shutil
from pathlib import Path

import pytest
from fastapi.routing import APIRoute
from fastapi.testclient import TestClient

from app.api.openapi import (
    AUTHENTICATED_ERRORS,
    LOCATION,
    NAMED_ENUMS,
    OPERATION_ERRORS,
    shared_schemas_with_optional_fields,
)
from app.core.config import Settings
from app.main import create_app, openapi_yaml
from tests.service.processes import start_serve

METHODS = {"get", "put", "post", "patch", "delete"}


@pytest.fixture(scope="module")
def app():
    return create_app(Settings(database_url="sqlite://"))


@pytest.fixture(scope="module")
def document(app):
    return app.openapi()


def operations(document):
    for path, item in document["paths"].items():
        for method, operation in item.items():
            yield path, method, operation


def operation(document, operation_id):
    return next(op for _, _, op in operations(document) if op["operationId"] == operation_id)


def resolved(document, response):
    """A response object, its $ref to components/responses followed."""
    if "$ref" in response:
        return document["components"]["responses"][response["$ref"].rsplit("/", 1)[1]]
    return response


def walk(node):
    if isinstance(node, dict):
        yield node
        for value in node.values():
            yield from walk(value)
    elif isinstance(node, list):
        for value in node:
            yield from walk(value)


def schema(document, name):
    return document["components"]["schemas"][name]


def test_openapi_yaml_is_current():
    committed = (Path(__file__).parents[2] / "openapi.yaml").read_text()
    assert committed == openapi_yaml(), "regenerate it: rlqr openapi > openapi.yaml"


def test_the_document_is_valid_openapi(document):
    validator = pytest.importorskip("openapi_spec_validator", reason="openapi-spec-validator is a dev extra")
    validator.validate(document)


def test_operation_ids_are_the_route_functions_names_and_the_dashboard_is_left_out(app, document):
    routes = {
        (route.path, method.lower()): route.name
        for route in app.state.endpoints  # the app's and its routers'
        if isinstance(route, APIRoute) and route.include_in_schema
        for method in route.methods
    }
    ids = [(path, method, op["operationId"]) for path, method, op in operations(document)]
    assert all(op_id == routes[(path, method)] for path, method, op_id in ids)
    assert len({op_id for _, _, op_id in ids}) == len(ids)
    assert all(path.startswith("/v1/") or path in ("/healthz", "/readyz") for path in document["paths"])
    assert "get_controller" in {op_id for _, _, op_id in ids}


def test_enums_are_named_components_referenced_everywhere(document):
    schemas = document["components"]["schemas"]
    named = {frozenset(s["enum"]): name for name, s in schemas.items() if "enum" in s}
    for name in ("FitState", "Layer", "Loss", "ParameterName", "OptimizerName", "DStructure", "Metric"):
        assert name in NAMED_ENUMS or name == "FitState"
        assert schemas[name]["type"] == "string" and schemas[name]["enum"]
    for owner, component in schemas.items():
        for node in walk(component):
            if node is not component and "enum" in node:
                assert frozenset(node["enum"]) not in named, f"{owner}: {node} inline, not a $ref"
    for _, _, op in operations(document):
        for node in walk(op):
            assert "enum" not in node or frozenset(node["enum"]) not in named, f"{op['operationId']}: {node}"
    assert schema(document, "FitOut")["properties"]["layer"]["$ref"] == "#/components/schemas/Layer"
    assert schema(document, "FitOut")["properties"]["state"]["$ref"] == "#/components/schemas/FitState"
    learn = schema(document, "FitCreate")["properties"]["learn"]["anyOf"][0]["items"]
    assert learn == {"$ref": "#/components/schemas/ParameterName"}
    optimizer = schema(document, "OptimizerSpec")["properties"]["name"]
    assert optimizer["$ref"] == "#/components/schemas/OptimizerName" and optimizer["default"] == "adam"
    layer = next(p for p in operation(document, "list_fits")["parameters"] if p["name"] == "layer")
    assert {"$ref": "#/components/schemas/Layer"} in layer["schema"]["anyOf"]


def test_integer_bounds_are_integers(document):
    bounds = ("minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum")
    for node in walk(document):
        if node.get("type") == "integer":
            assert all(isinstance(node[key], int) for key in bounds if key in node), node
    seed = schema(document, "FitCreate")["properties"]["seed"]
    assert seed["exclusiveMaximum"] == 2**63 and seed["minimum"] == 0


def test_binary_and_event_stream_responses_are_typed(document):
    plot = operation(document, "fit_plot")["responses"]["200"]["content"]
    assert plot == {
        "image/png": {"schema": {"type": "string", "format": "binary", "contentMediaType": "image/png"}}
    }
    controller = operation(document, "get_controller")["responses"]["200"]
    assert controller["content"]["application/json"]["schema"] == {
        "$ref": "#/components/schemas/ControllerOut"
    }
    for media_type in ("application/x-npz", "application/x-matlab-data"):
        assert controller["content"][media_type]["schema"]["format"] == "binary"
    assert "Content-Disposition" in controller["headers"]
    events = operation(document, "fit_events")["responses"]["200"]
    assert events["content"]["text/event-stream"]["schema"]["type"] == "string"
    for name in ("FitProgressEvent", "FitEndEvent", "FitRevokedEvent"):
        assert name in events["description"] and schema(document, name)["required"]
    summary = operation(document, "get_batch_summary")["responses"]["200"]["content"]
    assert summary["text/csv"]["schema"] == {"type": "string"}


def test_every_response_declares_its_headers(document):
    for _, _, op in operations(document):
        for status, response in op["responses"].items():
            headers = resolved(document, response).get("headers", {})
            assert "X-Request-ID" in headers, (op["operationId"], status)
            if status in ("429", "503"):
                assert "Retry-After" in headers, (op["operationId"], status)
            if status == "401":
                assert "WWW-Authenticate" in headers
            created = status in ("201", "202") and op["operationId"] in LOCATION
            assert ("Location" in headers) == created, (op["operationId"], status)
    assert LOCATION <= {op["operationId"] for _, _, op in operations(document)}
    for name, header in document["components"]["headers"].items():
        assert header["description"] and header["schema"], name


def test_each_operation_lists_the_errors_it_can_answer(document):
    ids = {op["operationId"] for _, _, op in operations(document)}
    assert set(OPERATION_ERRORS) <= ids, set(OPERATION_ERRORS) - ids
    for path, _, op in operations(document):
        statuses = {int(s) for s in op["responses"] if int(s) >= 400}
        body = op.get("requestBody", {}).get("content", {})
        if op.get("security"):  # all but the probes, /healthz and /readyz
            assert set(AUTHENTICATED_ERRORS) <= statuses, op["operationId"]
        assert (404 in statuses) == ("{" in path or 404 in OPERATION_ERRORS.get(op["operationId"], {}))
        if "application/json" in body:
            assert {400, 413, 415, 422} <= statuses, op["operationId"]
        elif "multipart/form-data" in body:  # a form it cannot parse is a 400; JSON there a 422
            assert {400, 413, 422} <= statuses and 415 not in statuses, op["operationId"]
        else:
            assert not statuses & {400, 413, 415}, op["operationId"]
        assert (409 in statuses) == (409 in OPERATION_ERRORS.get(op["operationId"], {})), op["operationId"]
        for status in statuses:
            problem = resolved(document, op["responses"][str(status)])
            assert problem["content"] == {
                "application/problem+json": {"schema": {"$ref": "#/components/schemas/ProblemDetail"}}
            }
    assert "HTTPValidationError" not in document["components"]["schemas"]  # a 422 is a problem too
    # The statuses any request can meet are described once, 405 among them.
    assert "405" in document["info"]["description"] and "Allow" in document["info"]["description"]
    assert "Allow" in document["components"]["responses"]["MethodNotAllowed"]["headers"]


def documented(document, method, path, status):
    op = document["paths"][path][method]
    return str(status) in op["responses"]


def test_the_statuses_the_service_answers_are_the_documented_ones(client, alice, document):
    """Each refusal, sent for real, answers a status its operation lists (JSON that does not
    parse a 422; bytes that are not UTF-8 a 400)."""
    cases = [
        ("post", "/v1/fits", "/v1/fits", {}, b"{bad", "application/json", 422),
        ("patch", "/v1/fits/{fit_id}", "/v1/fits/fit_" + "0" * 32, {}, b'"\xe9"', "application/json", 400),
        ("post", "/v1/fits", "/v1/fits", {}, b"{}", "text/plain", 415),
        ("post", "/v1/fits", "/v1/fits", None, b"{}", "application/json", 401),
        ("get", "/v1/fits/{fit_id}", "/v1/fits/fit_" + "0" * 32, {}, None, None, 404),
        ("get", "/v1/fits", "/v1/fits?stat=failed", {}, None, None, 422),
        ("get", "/v1/fits/{fit_id}/controller", "/v1/fits/x/controller?format=xls", {}, None, None, 422),
        ("post", "/v1/datasets/upload", "/v1/datasets/upload", {}, b"garbage", "multipart/form-data", 400),
        ("delete", "/v1/datasets/{dataset_id}", "/v1/datasets/ds_" + "0" * 32, {}, None, None, 404),
    ]
    for method, template, url, headers, body, media_type, status in cases:
        sent = (alice if headers is not None else {}) | ({"content-type": media_type} if media_type else {})
        response = client.request(method.upper(), url, content=body, headers=sent)
        assert response.status_code == status, (url, response.text)
        assert response.headers["x-request-id"]
        assert documented(document, method, template, status), (method, template, status)
    assert "UTF-8" in document["paths"]["/v1/fits"]["post"]["responses"]["400"]["description"]
    refused = client.put("/v1/fits", headers=alice)
    assert refused.status_code == 405 and refused.headers["allow"] == "GET, POST"
    created = client.post(
        "/v1/datasets",
        json={"name": "d", "trajectories": [{"states": [[0], [1]], "actions": [[1]]}]},
        headers=alice,
    )
    assert (
        created.status_code == 201 and created.headers["location"] == f"/v1/datasets/{created.json()['id']}"
    )
    assert set(created.json()) == set(schema(document, "DatasetOut")["required"])


def test_response_fields_always_sent_are_required(document):
    assert shared_schemas_with_optional_fields(document) == {}
    controller = schema(document, "ControllerOut")
    assert set(controller["required"]) == set(controller["properties"])
    assert {"D", "sigma", "worst_case_cost"} <= set(controller["required"])
    spec = schema(document, "FitSpec")
    assert set(spec["required"]) == set(spec["properties"])  # the spec as run: every field
    assert spec["properties"]["optimizer"]["$ref"] == "#/components/schemas/OptimizerSpecOut"
    assert set(schema(document, "OptimizerSpecOut")["required"]) == {"name", "lr", "momentum"}
    assert "required" not in schema(document, "OptimizerSpec")  # in a request, all may be left out
    page = schema(document, "Page_FitOut_")
    assert "next_page_token" in page["required"]
    problem = schema(document, "ProblemDetail")
    assert "errors" not in problem["required"] and "detail" in problem["required"]  # left out, not null


def test_specs_sweeps_and_counts_are_typed(document):
    fit_out = schema(document, "FitOut")["properties"]
    assert fit_out["spec"]["$ref"] == "#/components/schemas/FitSpec"
    for name in ("FitSpec", "FitCreate"):
        for field in ("known", "init"):
            assert (
                schema(document, name)["properties"][field]["$ref"] == "#/components/schemas/ParameterValues"
            )
    values = schema(document, "ParameterValues")
    assert set(values["properties"]) == set(schema(document, "ParameterName")["enum"])
    assert values["additionalProperties"] is False and values["properties"]["sigma"]["type"] == "number"
    assert schema(document, "BatchOut")["properties"]["counts"]["$ref"] == "#/components/schemas/StateCounts"
    sweep = schema(document, "BatchCreate")["properties"]["sweep"]["anyOf"][0]
    assert sweep == {"$ref": "#/components/schemas/Sweep"}
    assert schema(document, "Sweep")["properties"]["layer"]["anyOf"][0]["items"] == {
        "$ref": "#/components/schemas/Layer"
    }


def test_every_field_of_every_schema_is_described(document):
    """Spec fields, result fields, events, problems: every property says what it is."""
    undescribed = [
        f"{name}.{field}"
        for name, component in document["components"]["schemas"].items()
        for field, prop in (component.get("properties") or {}).items()
        if not prop.get("description")
    ]
    assert undescribed == []


ASSET = re.compile(r'(?:src|href)="([^"]+)"')


@pytest.mark.parametrize("page", ["/docs", "/redoc"])
def test_the_docs_pages_use_only_the_apps_own_assets(app, page):
    client = TestClient(app)
    html = client.get(page)
    assert html.status_code == 200 and html.headers["content-type"].startswith("text/html")
    assert "default-src 'self'" in html.headers["content-security-policy"]  # nothing from elsewhere
    assert not re.search(r"(?i)\b(https?:)?//", html.text.replace("<!--", "").replace("-->", "")), html.text
    assets = ASSET.findall(html.text)
    assert assets
    types = {
        ".js": ("text/javascript", "application/javascript"),
        ".css": ("text/css",),
        ".png": ("image/png",),
    }
    for url in assets:
        assert url.startswith("/docs/assets/"), url
        response = client.get(url)
        assert response.status_code == 200 and len(response.content) > 1000, url
        assert response.headers["content-type"].split(";")[0] in types[Path(url).suffix], url
    assert client.get("/openapi.json").json() == app.openapi()


CHROMIUM, DRIVER = shutil.which("chromium"), shutil.which("chromedriver")


@pytest.mark.processes
@pytest.mark.skipif(not (CHROMIUM and DRIVER), reason="needs Debian's chromium and chromium-driver")
def test_the_docs_pages_render_in_a_browser_from_the_service_alone(tmp_path):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By

    served = start_serve(tmp_path)
    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    flags = "--headless --no-sandbox --disable-gpu --disable-dev-shm-usage --disable-background-networking"
    for flag in (flags + " --disable-component-update --disable-sync --no-first-run").split():
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service(DRIVER), options=options)
    driver.implicitly_wait(20)
    base = str(served.client.base_url).rstrip("/")
    # What the page's Content-Security-Policy refuses, recorded from before its scripts run.
    record = (
        "window.refused = [];"
        " document.addEventListener('securitypolicyviolation', e => refused.push(e.blockedURI));"
    )
    driver.execute_cdp_cmd("Page.addScriptToEvaluateOnNewDocument", {"source": record})
    try:
        for page, rendered in (("/docs", ".swagger-ui .opblock-summary"), ("/redoc", "[data-section-id]")):
            driver.get(base + page)
            assert driver.find_elements(By.CSS_SELECTOR, rendered), f"{page} rendered nothing"
            assert "get_controller" in driver.page_source or "Get Controller" in driver.page_source
            loaded = driver.execute_script("return performance.getEntriesByType('resource').map(e => e.name)")
            refused = driver.execute_script("return window.refused")
            elsewhere = [url for url in loaded if not url.startswith(base + "/")]
            assert loaded and set(elsewhere) <= set(refused), (loaded, refused)  # ReDoc's logo: refused
    finally:
        driver.quit()
        served.client.close()
        served.process.terminate()
        served.process.wait(timeout=60)
