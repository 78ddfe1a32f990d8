"""HTTP semantics beyond the bodies: a method the path does not take is a 405 naming those it does."""

import pytest


@pytest.mark.parametrize(
    ("method", "path", "allowed"),
    [
        ("DELETE", "/v1/fits", "GET, POST"),
        ("PUT", "/v1/fits/fit_0123456789abcdef0123456789abcdef", "DELETE, GET, PATCH"),
        ("GET", "/v1/fits/fit_0123456789abcdef0123456789abcdef/cancel", "POST"),
        ("PATCH", "/v1/datasets", "GET, POST"),
        ("DELETE", "/v1/batches", "GET, POST"),
        ("PUT", "/v1/batches/bat_0123456789abcdef0123456789abcdef", "GET, PATCH"),
        ("POST", "/v1/batches/bat_0123456789abcdef0123456789abcdef/summary", "GET"),
        ("DELETE", "/v1/evaluations", "GET, POST"),
        ("POST", "/v1/fits/fit_0123456789abcdef0123456789abcdef/analysis", "GET"),
        ("POST", "/openapi.json", "GET, HEAD"),
        ("OPTIONS", "/v1/datasets/upload", "POST"),  # not the methods of /v1/datasets/{dataset_id}
        ("PUT", "/v1/datasets/ds_0123456789abcdef0123456789abcdef", "DELETE, GET"),
    ],
)
def test_a_method_the_path_does_not_take_is_405_with_allow(client, alice, method, path, allowed):
    response = client.request(method, path, headers=alice)
    assert response.status_code == 405
    assert response.headers["Allow"] == allowed
    assert response.headers["Content-Type"] == "application/problem+json"
