"""Per-tenant limits: requests per second and fits queued or running, as 429 with Retry-After."""

from fastapi.testclient import TestClient
from sqlalchemy import func, select

from app.main import create_app
from app.models import Fit
from tests.service.test_dashboard import sign_in


def test_requests_beyond_the_rate_are_429_for_that_tenant_only(settings, database, alice, bob):
    with TestClient(create_app(settings.model_copy(update={"rate_limit": "5/minute"}), database)) as client:
        answers = [client.get("/v1/fits", headers=alice).status_code for _ in range(7)]
        assert answers == [200] * 5 + [429] * 2
        refused = client.get("/v1/fits", headers=alice)
        assert refused.headers["content-type"].startswith("application/problem+json")
        assert 1 <= int(refused.headers["retry-after"]) <= 60
        assert client.get("/v1/fits", headers=bob).status_code == 200


def test_fits_beyond_the_tenants_queue_cap_are_429_and_not_stored(
    settings, database, alice, bob, expert_payload
):
    limited = settings.model_copy(update={"max_active_fits_per_tenant": 2})
    with TestClient(create_app(limited, database)) as client:
        ours = client.post("/v1/datasets", json=expert_payload, headers=alice).json()["id"]
        spec = {"dataset_id": ours, "layer": "dare", "learn": ["A_bar", "B_bar"]}
        assert client.post("/v1/fits", json=spec, headers=alice).status_code == 202
        batch = client.post("/v1/batches", json={"spec": spec, "sweep": {"seed": [1, 2]}}, headers=alice)
        assert batch.status_code == 429 and batch.headers["retry-after"] == "30"
        assert client.post("/v1/fits", json=spec, headers=alice).status_code == 202
        third = client.post("/v1/fits", json=spec, headers=alice)
        assert third.status_code == 429 and "cap of 2" in third.json()["detail"]
        with database.session() as session:
            assert session.scalar(select(func.count()).select_from(Fit)) == 2
        theirs = client.post("/v1/datasets", json=expert_payload, headers=bob).json()["id"]
        assert client.post("/v1/fits", json=spec | {"dataset_id": theirs}, headers=bob).status_code == 202
        first = client.get("/v1/fits", headers=alice).json()["items"][0]["id"]
        client.post(f"/v1/fits/{first}/cancel", headers=alice)
        assert client.post("/v1/fits", json=spec, headers=alice).status_code == 202  # room again


def test_dashboard_pages_count_against_the_tenants_rate_as_the_api_does(settings, database, alice, bob):
    with TestClient(create_app(settings.model_copy(update={"rate_limit": "5/minute"}), database)) as client:
        sign_in(client, alice)  # its first page counts
        answers = [client.get("/").status_code for _ in range(3)]
        answers.append(client.get("/v1/fits", headers=alice).status_code)  # the same tenant's count
        refused = client.get("/datasets")
        assert answers == [200] * 4 and refused.status_code == 429, refused.text
        assert 1 <= int(refused.headers["retry-after"]) <= 60
        assert client.get("/v1/fits", headers=bob).status_code == 200
