"""The OpenAPI document as clients and their generators read it, and the docs pages that show
it without a network (`/docs`: Swagger UI, `/redoc`: ReDoc, their assets served by the app).

FastAPI writes the document from the routes; `finish` then makes it say what the service does:

1. operationIds are the route functions' names (`operation_id`, the app's
   `generate_unique_id_function`), checked unique.
2. Named enums: an inline `enum` schema with the values of one of NAMED_ENUMS (or of an enum
   component pydantic made, such as FitState) becomes a `$ref` to the component of that name.
   An enum component pydantic made without a description (its class has no docstring) has
   the one NAMED_ENUMS gives.
3. Integer bounds are written as integers (pydantic writes `maximum: 4096.0`).
4. Media types: error bodies are application/problem+json; a binary response (image/png, the
   controller as .npz or .mat) is `type: string, format: binary` with its `contentMediaType`,
   text (CSV) a string, the event stream a string whose events are described (EVENT_SCHEMAS).
5. Headers: X-Request-ID on every response, Retry-After on 429 and 503, WWW-Authenticate on
   401, Location on the creates that send it (LOCATION).
6. Errors: each operation lists the statuses it can answer (`errors_of`): what every
   authenticated operation can (401, 422, 429, 503), what a body adds (413; for JSON 415, and
   400 for bytes that are not UTF-8, while text that does not parse as JSON is a 422; for a
   multipart form, 400 if it cannot be parsed), 404 for a path with an id, and
   OPERATION_ERRORS, checked against the services.
   Statuses any request can meet (405, framing errors) are described once, in PROTOCOL_ERRORS.
7. Required-but-nullable: a schema that only responses use lists every property as required:
   the service sends every field, null included (SOMETIMES_OMITTED names the exceptions).
"""

import copy
from collections.abc import Iterator, Mapping
from enum import Enum
from importlib import resources
from pathlib import Path
from typing import Any, get_args

from fastapi import FastAPI
from fastapi.openapi.docs import get_redoc_html, get_swagger_ui_html
from fastapi.openapi.utils import get_openapi
from fastapi.responses import HTMLResponse
from fastapi.routing import APIRoute
from fastapi.staticfiles import StaticFiles

from app.api.problems import PROBLEM_JSON, PROBLEM_STATUSES, ProblemDetail
from app.metrics import Metric
from app.models import FitState
from robustlqr.imitation.spec import DStructure, Loss, OptimizerName
from robustlqr.params import Layer, ParameterName

REF = "#/components/schemas/{model}"
Schema = dict[str, Any]


def operation_id(route: APIRoute) -> str:
    """An operation's id: its route function's name (`list_fits`, `get_controller`)."""
    return route.name


def _values(kind: Any) -> tuple[str, ...]:
    if isinstance(kind, type) and issubclass(kind, Enum):
        return tuple(str(member.value) for member in kind)
    return get_args(kind)


# The enums the document names: component name -> (type, description). A schema listing the
# same values (in any order) anywhere in the document becomes a `$ref` to the component.
NAMED_ENUMS: dict[str, tuple[Any, str]] = {
    "FitState": (FitState, "queued -> running -> succeeded | failed | cancelled"),
    "Layer": (
        Layer,
        "robust (LMI-Robust-LQR), lmi (LMI-LQR), dare (exact Riccati LQR), finite_horizon (a plan"
        " over `horizon` steps, acting by its first gain)",
    ),
    "Loss": (Loss, "action: behaviour cloning on the demonstrated states; trajectory: the paper's rollouts"),
    "ParameterName": (
        ParameterName,
        "the parameters of a layer: the nominal model, its uncertainty set, costs",
    ),
    "OptimizerName": (OptimizerName, "the optimiser"),
    "DStructure": (DStructure, "how a learned D is parameterised"),
    "Metric": (Metric, "a fit's final metric, to sort, filter or choose the best by"),
}


def _named_enums(components: Mapping[str, Schema]) -> dict[frozenset[str], str]:
    """Values -> component name: NAMED_ENUMS, and the enum components pydantic made itself."""
    named: dict[frozenset[str], str] = {}
    found = {name: schema["enum"] for name, schema in components.items() if "enum" in schema}
    for name, values in [*((n, _values(kind)) for n, (kind, _) in NAMED_ENUMS.items()), *found.items()]:
        key = frozenset(values)
        if named.setdefault(key, name) != name and name not in NAMED_ENUMS:
            raise ValueError(f"enum components {named[key]} and {name} have the same values")
    return named


NO_CONTROLLER = "The fit has no controller yet: it has not succeeded, nor been cancelled after it ran"
# Statuses every operation that takes a key can answer.
AUTHENTICATED_ERRORS = (401, 422, 429, 503)
# Per operation, what its service can refuse beyond those (checked against app/services: who
# raises ConflictError, NotFoundError on a body field, QueueFullError, BusyError), with what.
OPERATION_ERRORS: dict[str, dict[int, str]] = {
    "delete_dataset": {409: "A fit on the dataset is queued or running: cancel it first"},
    "create_fit": {
        404: "No dataset `dataset_id` for this tenant",
        429: "Too many requests, or this tenant has as many queued or running fits as it may;"
        " see Retry-After",
    },
    "create_batch": {
        404: "No dataset `dataset_id` (of one of the fits) for this tenant",
        429: "Too many requests, or the batch's fits would pass this tenant's cap on queued or"
        " running fits; see Retry-After",
    },
    "cancel_fit": {409: "The fit has finished already (succeeded, failed or cancelled)"},
    "delete_fit": {409: "The fit is running: cancel it first"},
    "get_controller": {409: NO_CONTROLLER},
    "get_fit_analysis": {409: NO_CONTROLLER},
    "get_fit_analysis_plot": {409: f"{NO_CONTROLLER} (the response and poles plots need it)"},
    "ready": {
        503: "Not ready: the problem's `checks`, as in the 200, say which check failed (database,"
        " migrations, workers)"
    },
    "create_evaluation": {
        404: "No fit `fit_id` for this tenant",
        409: f"{NO_CONTROLLER} (the fit `fit_id`)",
        503: "The database is busy, or this API process has as many evaluations running as it"
        " takes; see Retry-After",
    },
}
# The creates that answer with a Location header naming what they made.
LOCATION = {"create_dataset", "upload_dataset", "create_fit", "create_batch"}
# The operations whose 200 is a file to save when a `format` query asks for one.
DOWNLOADS = {"get_controller", "get_batch_summary"}
# Fields of response schemas that are left out of a response rather than sent as null.
SOMETIMES_OMITTED = {"ProblemDetail": {"errors"}, "ParameterValues": set(get_args(ParameterName))}

PROTOCOL_ERRORS = """
## Errors

Every error answers with an RFC 9457 problem (`application/problem+json`, the ProblemDetail
schema) whose `errors` names the fields at fault. Each operation lists the statuses it can
answer; besides those, any request can meet:

- 404 for a path that names no operation, and 405 (with `Allow`) for a method its path does
  not have;
- 413 for a body larger than the limit, 415 for a `Content-Encoding` (send the bytes as they
  are), 501 for a `Transfer-Encoding` other than chunked, 400 for a request with both
  `Transfer-Encoding` and `Content-Length`.

A 429 or 503 carries `Retry-After` (seconds); every response carries `X-Request-ID` (the
client's, if it sent a sane one), which the service's log lines carry too.

## Generated clients

openapi-python-client reads this document with the repository's openapi-python-client.yaml:
it makes the PNG plots bytes, and keeps fields named `D` apart from the generated code's own
variable `d` (its attribute for `D` is `d`).
"""

HEADERS: dict[str, Schema] = {
    "X-Request-ID": {
        "description": "The request's id (the client's X-Request-ID if it sent one of 1 to 64"
        " characters A-Z a-z 0-9 . _ -, else a new one), as the service's log lines name it",
        "schema": {"type": "string"},
    },
    "Retry-After": {
        "description": "Seconds to wait before retrying",
        "schema": {"type": "integer", "minimum": 1},
    },
    "Location": {"description": "The path of what the request created", "schema": {"type": "string"}},
    "WWW-Authenticate": {"description": "Bearer", "schema": {"type": "string"}},
    "Allow": {"description": "The methods the path has", "schema": {"type": "string"}},
    "Content-Disposition": {
        "description": "attachment; filename=...: sent with a file (format=npz, mat or csv)",
        "schema": {"type": "string"},
    },
}
ERROR_HEADERS = {401: ("WWW-Authenticate",), 405: ("Allow",), 429: ("Retry-After",), 503: ("Retry-After",)}
RESPONSE_NAMES = {
    400: "BadRequest",
    401: "Unauthorized",
    404: "NotFound",
    405: "MethodNotAllowed",
    409: "Conflict",
    413: "PayloadTooLarge",
    415: "UnsupportedMediaType",
    422: "InvalidRequest",
    429: "TooManyRequests",
    503: "ServiceUnavailable",
}
SUCCESS_DESCRIPTIONS = {
    "200": "OK",
    "201": "Created (Location names it)",
    "202": "Accepted: queued (Location names it)",
    "204": "Done; no body",
}

_LOSSES = {
    "type": "array",
    "items": {
        "type": "object",
        "properties": {
            "iteration": {"type": "integer"},
            "train_loss": {"type": "number"},
            "validation_loss": {"type": ["number", "null"]},
        },
        "required": ["iteration", "train_loss", "validation_loss"],
    },
    "description": "the iterations recorded since the previous event",
}
# The data (JSON) of each event of a fit's stream.
EVENT_SCHEMAS: dict[str, Schema] = {
    "FitProgressEvent": {
        "type": "object",
        "description": "`event: progress`: the fit's state and how far it is, and its new losses",
        "properties": {
            "state": {"$ref": "#/components/schemas/FitState", "description": "the fit's state now"},
            "iteration": {"type": "integer", "description": "iterations run"},
            "total": {"type": "integer", "description": "iterations asked for"},
            "phase": {
                "type": ["string", "null"],
                "description": "what a running fit is doing (preparing, training, judging candidates);"
                " null when it is not running",
            },
            "losses": _LOSSES,
        },
        "required": ["state", "iteration", "total", "losses"],
    },
    "FitEndEvent": {
        "type": "object",
        "description": "`event: end`, the last: the fit's final state (`deleted` if it was deleted"
        " meanwhile, then without `error`) and its error (null unless it failed)",
        "properties": {
            "state": {
                "anyOf": [{"$ref": "#/components/schemas/FitState"}, {"const": "deleted"}],
                "description": "the fit's final state, or deleted",
            },
            "error": {"type": ["string", "null"], "description": "why it failed; null otherwise"},
        },
        "required": ["state"],
    },
    "FitRevokedEvent": {
        "type": "object",
        "description": "`event: revoked`, the last: the key that opened the stream was revoked",
        "properties": {"error": {"type": "string", "description": "the API key was revoked"}},
        "required": ["error"],
    },
}
EVENT_STREAM_DESCRIPTION = (
    "Server-sent events, each `event: NAME` and one `data:` line of JSON: `progress`"
    " (FitProgressEvent) as the fit runs, then one `end` (FitEndEvent); or one `revoked`"
    " (FitRevokedEvent) if the key is revoked while the stream is open."
)


def _binary(media_type: str) -> Schema:
    return {"type": "string", "format": "binary", "contentMediaType": media_type}


def document(app: FastAPI) -> dict[str, Any]:
    """The app's document (built once)."""
    if app.openapi_schema is None:
        schema = get_openapi(
            title=app.title,
            version=app.version,
            description=(app.description or "") + "\n" + PROTOCOL_ERRORS,
            routes=app.routes,
        )
        app.openapi_schema = finish(schema)
    return app.openapi_schema


def finish(schema: dict[str, Any]) -> dict[str, Any]:
    """FastAPI's document, made to say what the service does (this module's docstring)."""
    components = schema.setdefault("components", {})
    schemas: dict[str, Schema] = components.setdefault("schemas", {})
    _check_operation_ids(schema)
    _rename_split_schemas(schema, schemas)
    schemas.update(copy.deepcopy(EVENT_SCHEMAS))
    problem = ProblemDetail.model_json_schema(ref_template=REF, mode="serialization")
    schemas.update(problem.pop("$defs", {}) | {"ProblemDetail": problem})
    _name_enums(schema, schemas)
    for node in _schemas_in(schema):
        _integer_bounds(node)
    components["headers"] = copy.deepcopy(HEADERS)
    components["responses"] = {
        RESPONSE_NAMES[status]: _problem(status, PROBLEM_STATUSES[status])
        for status in sorted(RESPONSE_NAMES)
    }
    for path, _, operation in _operations(schema):
        _successes(operation)
        operation["responses"].update(_errors(errors_of(path, operation)))
    _require_response_fields(schema, schemas)
    _drop_unused(schema, schemas)
    return schema


def _drop_unused(schema: Mapping[str, Any], schemas: dict[str, Schema]) -> None:
    """FastAPI's validation error schemas, whose responses the problems replace."""
    for name in ("HTTPValidationError", "ValidationError"):
        if name in schemas and name not in _closure(
            [schema["paths"], schema["components"]["responses"]], schemas
        ):
            del schemas[name]


def _rename_split_schemas(schema: dict[str, Any], schemas: dict[str, Schema]) -> None:
    """pydantic's X-Input and X-Output (a model both requests and responses use, whose response
    schema requires more) as X and XOut: generators name classes by title, the same for both."""
    renamed = {}
    for name in list(schemas):
        for suffix, new in (("-Input", ""), ("-Output", "Out")):
            if name.endswith(suffix):
                renamed[name] = name.removesuffix(suffix) + new
    for old, new in renamed.items():
        if new in schemas:
            raise ValueError(f"{old} cannot be renamed {new}: a schema has that name")
        schemas[new] = schemas.pop(old) | {"title": new}
    for node in _walk(schema):
        ref = node.get("$ref")
        if isinstance(ref, str) and ref.removeprefix("#/components/schemas/") in renamed:
            node["$ref"] = "#/components/schemas/" + renamed[ref.removeprefix("#/components/schemas/")]


def _operations(schema: Mapping[str, Any]) -> Iterator[tuple[str, str, dict[str, Any]]]:
    for path, item in schema.get("paths", {}).items():
        for method, operation in item.items():
            yield path, method, operation


def _check_operation_ids(schema: Mapping[str, Any]) -> None:
    seen: dict[str, str] = {}
    for path, method, operation in _operations(schema):
        where = f"{method.upper()} {path}"
        if (earlier := seen.setdefault(operation["operationId"], where)) != where:
            raise ValueError(f"operationId {operation['operationId']} of both {earlier} and {where}")


def _walk(node: Any) -> Iterator[dict[str, Any]]:
    if isinstance(node, dict):
        yield node
        for value in node.values():
            yield from _walk(value)
    elif isinstance(node, list):
        for value in node:
            yield from _walk(value)


def _schemas_in(schema: Mapping[str, Any]) -> Iterator[dict[str, Any]]:
    yield from _walk(schema.get("paths", {}))
    yield from _walk(schema.get("components", {}).get("schemas", {}))


def _name_enums(schema: dict[str, Any], schemas: dict[str, Schema]) -> None:
    for enum_name, (_, description) in NAMED_ENUMS.items():
        if enum_name in schemas:
            schemas[enum_name].setdefault("description", description)
    named = _named_enums(schemas)
    used: set[str] = set()
    for name, node in [(None, n) for n in _walk(schema.get("paths", {}))] + [
        (name, n) for name, component in schemas.items() for n in _walk(component)
    ]:
        values = node.get("enum")
        if not isinstance(values, list) or (name is not None and node is schemas[name]):
            continue
        target = named.get(frozenset(values))
        if target is None or not all(isinstance(v, str) for v in values):
            continue
        kept = {key: node[key] for key in ("description", "default") if key in node}
        node.clear()
        node.update({"$ref": f"#/components/schemas/{target}"} | kept)
        used.add(target)
    for name in used:
        if name in NAMED_ENUMS:
            kind, description = NAMED_ENUMS[name]
            schemas[name] = {
                "type": "string",
                "enum": list(_values(kind)),
                "title": name,
                "description": description,
            }
    ordered = sorted(schemas.items())
    schemas.clear()
    schemas.update(ordered)


def _integer_bounds(node: dict[str, Any]) -> None:
    if node.get("type") != "integer":
        return
    for key in ("minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum", "multipleOf"):
        value = node.get(key)
        if isinstance(value, float) and value.is_integer():
            node[key] = int(value)


def _problem(status: int, description: str) -> Schema:
    headers = {
        name: {"$ref": f"#/components/headers/{name}"}
        for name in ("X-Request-ID", *ERROR_HEADERS.get(status, ()))
    }
    return {
        "description": description,
        "headers": headers,
        "content": {PROBLEM_JSON: {"schema": {"$ref": "#/components/schemas/ProblemDetail"}}},
    }


def errors_of(path: str, operation: Mapping[str, Any]) -> dict[int, str | None]:
    """The error statuses the operation can answer, each with its own description (None: the
    status's usual one)."""
    errors: dict[int, str | None] = {}
    if operation.get("security"):
        errors |= dict.fromkeys(AUTHENTICATED_ERRORS)
    else:
        errors[422] = None  # every operation refuses unknown query parameters
    if "{" in path:
        errors[404] = None
    body = operation.get("requestBody", {}).get("content", {})
    if any(media_type.endswith("json") for media_type in body):
        errors |= {400: "The body is not UTF-8 text (JSON that does not parse is a 422)"}
        errors |= dict.fromkeys((413, 415, 422))
    if "multipart/form-data" in body:
        errors |= {400: "The multipart form could not be parsed", 413: None, 422: None}
    errors |= OPERATION_ERRORS.get(operation["operationId"], {})
    return dict(sorted(errors.items()))


def _errors(errors: Mapping[int, str | None]) -> dict[str, Schema]:
    responses: dict[str, Schema] = {}
    for status, description in errors.items():
        if description is None:
            responses[str(status)] = {"$ref": f"#/components/responses/{RESPONSE_NAMES[status]}"}
        else:
            responses[str(status)] = _problem(status, description)
    return responses


def _successes(operation: dict[str, Any]) -> None:
    responses = operation["responses"]
    for status in [s for s in responses if int(s) >= 400]:  # FastAPI's defaults: replaced
        del responses[status]
    for status, response in responses.items():
        if response.get("description") == "Successful Response":
            response["description"] = SUCCESS_DESCRIPTIONS.get(status, "OK")
        headers = response.setdefault("headers", {})
        if operation["operationId"] in LOCATION and status in ("201", "202"):
            headers["Location"] = {"$ref": "#/components/headers/Location"}
        if operation["operationId"] in DOWNLOADS and status == "200":
            headers["Content-Disposition"] = {"$ref": "#/components/headers/Content-Disposition"}
        headers["X-Request-ID"] = {"$ref": "#/components/headers/X-Request-ID"}
        content = response.get("content")
        if content is None:
            continue
        for media_type, media in content.items():
            if media.get("schema"):
                continue
            if media_type == "text/event-stream":
                media["schema"] = {"type": "string", "description": EVENT_STREAM_DESCRIPTION}
                response["description"] = EVENT_STREAM_DESCRIPTION
            elif media_type.startswith("text/"):
                media["schema"] = {"type": "string"}
            elif not media_type.endswith("json"):
                media["schema"] = _binary(media_type)


def _refs(node: Any) -> Iterator[str]:
    for item in _walk(node):
        ref = item.get("$ref")
        if isinstance(ref, str) and ref.startswith("#/components/schemas/"):
            yield ref.removeprefix("#/components/schemas/")


def _closure(roots: list[Any], schemas: Mapping[str, Schema]) -> set[str]:
    found: set[str] = set()
    pending = [name for root in roots for name in _refs(root)]
    while pending:
        name = pending.pop()
        if name not in found and name in schemas:
            found.add(name)
            pending.extend(_refs(schemas[name]))
    return found


def _inputs_and_outputs(schema: Mapping[str, Any]) -> tuple[set[str], set[str]]:
    """The component schemas requests use, and those responses use."""
    schemas = schema["components"]["schemas"]
    inputs, outputs = [], []
    for _, _, operation in _operations(schema):
        inputs += [operation.get("parameters", []), operation.get("requestBody", {})]
        outputs += [response.get("content", {}) for response in operation["responses"].values()]
    outputs += [EVENT_SCHEMAS]
    return _closure(inputs, schemas), _closure(outputs, schemas)


def _require_response_fields(schema: Mapping[str, Any], schemas: dict[str, Schema]) -> None:
    inputs, outputs = _inputs_and_outputs(schema)
    for name in sorted(outputs - inputs):
        properties = schemas[name].get("properties")
        if properties:
            omitted = SOMETIMES_OMITTED.get(name, set())
            schemas[name]["required"] = [field for field in properties if field not in omitted]


def shared_schemas_with_optional_fields(schema: Mapping[str, Any]) -> dict[str, list[str]]:
    """Schemas both requests and responses use that leave properties out of `required`: in a
    response those are always sent, so the model needs pydantic's
    `json_schema_serialization_defaults_required` (the document then has schemas X for requests
    and XOut for responses). Empty when the document is right."""
    inputs, outputs = _inputs_and_outputs(schema)
    schemas = schema["components"]["schemas"]
    found = {}
    for name in sorted(inputs & outputs):
        sent = set(schemas[name].get("required", [])) | SOMETIMES_OMITTED.get(name, set())
        optional = [field for field in schemas[name].get("properties", {}) if field not in sent]
        if optional:
            found[name] = optional
    return found


# The docs pages' assets, from the fastapi-offline package (MIT): Swagger UI and ReDoc builds.
ASSETS = Path(str(resources.files("fastapi_offline") / "static"))
ASSETS_URL = "/docs/assets"
# The pages load nothing from elsewhere: ReDoc's sidebar asks another host for its logo, which
# the browser refuses here (the logo is then left out, as it is offline). Their scripts are
# inline (Swagger UI's set-up) and build styles and ReDoc's search worker at run time.
DOCS_SECURITY_HEADERS = {
    "Content-Security-Policy": "default-src 'self'; script-src 'self' 'unsafe-inline'; style-src 'self'"
    " 'unsafe-inline'; img-src 'self' data:; worker-src 'self' blob:; frame-ancestors 'none'",
    "X-Content-Type-Options": "nosniff",
}


def install(app: FastAPI) -> None:
    """The document at app.openapi_url, `/docs` and `/redoc` with their assets (no CDN)."""
    app.openapi = lambda: document(app)  # type: ignore[method-assign]  # FastAPI's documented way
    app.mount(ASSETS_URL, StaticFiles(directory=ASSETS), name="docs-assets")

    @app.get("/docs", include_in_schema=False)
    async def swagger_ui() -> HTMLResponse:
        return _secured(
            get_swagger_ui_html(
                openapi_url=app.openapi_url or "/openapi.json",
                title=f"{app.title}: API",
                swagger_js_url=f"{ASSETS_URL}/swagger-ui-bundle.js",
                swagger_css_url=f"{ASSETS_URL}/swagger-ui.css",
                swagger_favicon_url=f"{ASSETS_URL}/favicon.png",
                swagger_ui_parameters={"validatorUrl": None},
            )
        )

    @app.get("/redoc", include_in_schema=False)
    async def redoc() -> HTMLResponse:
        return _secured(
            get_redoc_html(
                openapi_url=app.openapi_url or "/openapi.json",
                title=f"{app.title}: API",
                redoc_js_url=f"{ASSETS_URL}/redoc.standalone.js",
                redoc_favicon_url=f"{ASSETS_URL}/favicon.png",
                with_google_fonts=False,
            )
        )


def _secured(page: HTMLResponse) -> HTMLResponse:
    page.headers.update(DOCS_SECURITY_HEADERS)
    return page
