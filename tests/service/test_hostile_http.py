"""Requests whose encoding no schema describes, sent as bytes to a running service (uvicorn, on
each database): transfer and content codings, chunked bodies, and query strings and headers
drawn at random. The service answers each with a success or a problem+json refusal; never a
5xx, never a dropped connection, and a refusal stores nothing."""

import gzip
import io
import json
import socket
from urllib.parse import quote, urlsplit

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.service.conftest import BOTH_DATABASES

BODY = json.dumps({"name": "x", "trajectories": [{"states": [[0.0], [1.0]], "actions": [[0.5]]}]}).encode()


def exchange(service, request: bytes) -> tuple[int, bytes, bytes]:
    """Status, head and body of the one answer to `request` (the connection closes after it)."""
    address = urlsplit(str(service.base_url))
    with socket.create_connection((address.hostname, address.port), timeout=30) as connection:
        connection.sendall(request)
        answer = b""
        while chunk := connection.recv(1 << 16):
            answer += chunk
    assert answer, "the service closed the connection without an answer"
    head, _, body = answer.partition(b"\r\n\r\n")
    return int(head.split(b" ")[1]), head, body


def post(service, path: str, headers: dict[str, str], body: bytes) -> tuple[int, bytes, bytes]:
    lines = [f"POST {path} HTTP/1.1", "Host: test", "Connection: close", key_line(service)]
    lines += [f"{name}: {value}" for name, value in headers.items()]
    return exchange(service, ("\r\n".join(lines) + "\r\n\r\n").encode() + body)


def key_line(service) -> str:
    return f"Authorization: {service.headers['Authorization']}"


def chunked(data: bytes, size: int = 1000) -> bytes:
    pieces = (data[i : i + size] for i in range(0, len(data), size))
    return b"".join(b"%x\r\n%s\r\n" % (len(piece), piece) for piece in pieces) + b"0\r\n\r\n"


def stored(service) -> int:
    return len(service.get("/v1/datasets", params={"page_size": 500}).json()["items"])


def test_chunked_bodies_are_read_and_held_to_the_body_limit(service):
    json_headers = {"Content-Type": "application/json", "Transfer-Encoding": "chunked"}
    status, _, body = post(service, "/v1/datasets", json_headers, chunked(BODY, 7))
    assert status == 201, body
    archive = io.BytesIO()
    np.savez_compressed(archive, states=np.zeros((2, 4, 2)), actions=np.ones((2, 3, 1)))
    form = (
        b'--B\r\nContent-Disposition: form-data; name="name"\r\n\r\nchunked\r\n'
        b'--B\r\nContent-Disposition: form-data; name="file"; filename="d.npz"\r\n\r\n'
        + archive.getvalue()
        + b"\r\n--B--\r\n"
    )
    form_headers = {"Content-Type": "multipart/form-data; boundary=B", "Transfer-Encoding": "chunked"}
    status, _, body = post(service, "/v1/datasets/upload", form_headers, chunked(form, 100))
    assert status == 201 and json.loads(body)["lengths"] == [3, 3], body
    before = stored(service)
    too_big = b'{"name": "' + b"x" * (21 << 20) + b'"}'
    status, head, body = post(service, "/v1/datasets", json_headers, chunked(too_big, 1 << 20))
    assert status == 413 and b"application/problem+json" in head, body
    assert stored(service) == before


def test_codings_the_service_does_not_decode_are_refused_and_store_nothing(service):
    before = stored(service)
    compressed = gzip.compress(BODY)
    for headers, body, status, field in (
        (
            {"Content-Encoding": "gzip", "Content-Length": str(len(compressed))},
            compressed,
            415,
            "Content-Encoding",
        ),
        ({"Content-Encoding": "br", "Content-Length": str(len(BODY))}, BODY, 415, "Content-Encoding"),
    ):
        answer_status, head, answer = post(
            service, "/v1/datasets", {"Content-Type": "application/json"} | headers, body
        )
        assert answer_status == status and b"application/problem+json" in head, answer
        assert field in [e["field"] for e in json.loads(answer)["errors"]]
    # A transfer coding but chunked: h11 (what `rlqr serve` runs) refuses it as a plain 400;
    # behind a server that passes it on, the app answers 501 (tests/service/test_validation.py).
    status, _, _ = post(
        service,
        "/v1/datasets",
        {"Content-Type": "application/json", "Transfer-Encoding": "gzip, chunked"},
        chunked(compressed),
    )
    assert status in (400, 501)
    both = {"Content-Type": "application/json", "Transfer-Encoding": "chunked", "Content-Length": "5"}
    status, head, answer = post(service, "/v1/datasets", both, chunked(BODY))
    assert status == 400 and b"application/problem+json" in head, answer
    for malformed in (  # refused by the HTTP parser itself, before the app: a plain 400
        {"Content-Length": "5", "Content-Length ": "6"},
    ):
        status, _, _ = post(
            service, "/v1/datasets", {"Content-Type": "application/json"} | malformed, chunked(BODY)
        )
        assert status == 400
    status, _, _ = post(service, "/v1/datasets", {"Transfer-Encoding": "chunked"}, b"zz\r\nabc\r\n0\r\n\r\n")
    assert status == 400
    assert stored(service) == before


QUERY_TEXT = st.text(st.characters(codec="utf-8"), max_size=30)
LIST_PATHS = ["/v1/datasets", "/v1/fits", "/v1/batches", "/v1/evaluations", "/v1/batches/bt_0/fits"]
QUERY_NAMES = [
    "page_size",
    "page_token",
    "state",
    "layer",
    "dataset_id",
    "batch_id",
    "tag",
    "filter",
    "sort",
    "fit_id",
    "n",
]


@settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
@given(
    path=st.sampled_from(LIST_PATHS),
    query=st.lists(st.tuples(st.sampled_from(QUERY_NAMES) | QUERY_TEXT, QUERY_TEXT), max_size=4),
    header=st.sampled_from(["Idempotency-Key", "X-Request-ID", "Accept", "If-None-Match", "Cookie"]),
    value=st.text(
        st.characters(min_codepoint=0x20, max_codepoint=0xFF, exclude_characters="\x7f"), max_size=300
    ),
)
def test_any_query_string_and_header_value_gets_an_answer_not_an_error(service, path, query, header, value):
    """Every (percent-encoded) query string and every printable header value: a 200 or a 4xx
    problem+json. The text of a query is any Unicode, lone surrogates excepted (UTF-8 cannot
    carry them), and header values any printable Latin-1 byte, as HTTP allows."""
    query_string = "&".join(f"{quote(name, safe='')}={quote(text, safe='')}" for name, text in query)
    target = f"{path}?{query_string}" if query_string else path
    lines = [f"GET {target} HTTP/1.1", "Host: test", "Connection: close", key_line(service)]
    request = (
        ("\r\n".join(lines) + "\r\n").encode() + f"{header}: ".encode() + value.strip().encode("latin-1")
    )
    status, head, body = exchange(service, request + b"\r\n\r\n")
    assert status < 500, body
    if status >= 400:
        assert b"application/problem+json" in head, (status, body)


FIELDS = [
    "train_loss",
    "validation_loss",
    "worst_case_cost",
    "spectral_radius",
    "created_at",
    "name",
    "state",
    "spec.seed",
    "spec.horizon",
    "spec.optimizer.lr",
    "spec.loss",
    "spec.known",
    "spec.optimizer.lr.x",
    "spec.",
    "-spec.seed",
]
OPERATORS = ["=", "!=", "<", "<=", ">", ">=", "==", "<>", "", " = "]
VALUES = (
    QUERY_TEXT | st.floats().map(repr) | st.integers().map(str) | st.sampled_from(["dare", "null", "1e308"])
)


@BOTH_DATABASES
@settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
@given(
    filters=st.lists(
        st.tuples(st.sampled_from(FIELDS) | QUERY_TEXT, st.sampled_from(OPERATORS), VALUES), max_size=3
    ),
    sort=st.sampled_from(FIELDS) | QUERY_TEXT,
    tags=st.lists(QUERY_TEXT, max_size=3),
)
def test_any_filter_sort_and_tags_of_the_fit_listing_get_an_answer_not_an_error(service, filters, sort, tags):
    """The fit listing's query language (FIELD OP VALUE, a sort field, tags), with fields right
    and wrong, any operator and any value, on each database: a 200 or a 422 problem+json naming
    the parameter."""
    if not service.get("/v1/fits").json()["items"]:  # fits to filter: queued, then run by the worker
        dataset = service.post("/v1/datasets", content=BODY, headers={"Content-Type": "application/json"})
        for seed in (0, 1):
            spec = {"dataset_id": dataset.json()["id"], "layer": "dare", "iterations": 2, "seed": seed}
            assert service.post("/v1/fits", json=spec | {"tags": ["a"]}).status_code == 202
    query = [("filter", f"{field}{op}{value}") for field, op, value in filters] + [("sort", sort)]
    query += [("tag", tag) for tag in tags]
    response = service.get("/v1/fits", params=query)
    assert response.status_code in (200, 422), response.text
    if response.status_code == 422:
        assert response.headers["content-type"].startswith("application/problem+json")
        assert {e["field"] for e in response.json()["errors"]} <= {"filter", "sort", "tag"}
