"""Idempotency-Key: a retried POST gets the first answer again."""

from sqlalchemy import func, select

from app.models import Dataset


def test_idempotency_key_replays_the_first_response(client, alice, database, expert_payload):
    headers = alice | {"Idempotency-Key": "upload-1"}
    first = client.post("/v1/datasets", json=expert_payload, headers=headers)
    again = client.post("/v1/datasets", json=expert_payload, headers=headers)
    assert first.status_code == again.status_code == 201 and first.json() == again.json()
    assert again.headers["location"] == first.headers["location"]
    with database.session() as session:
        assert session.scalar(select(func.count()).select_from(Dataset)) == 1
    different = client.post("/v1/datasets", json=expert_payload | {"name": "other"}, headers=headers)
    assert different.status_code == 422 and different.json()["errors"][0]["field"] == "Idempotency-Key"
    spec = {"dataset_id": first.json()["id"], "layer": "dare", "learn": ["A_bar", "B_bar"]}
    fit_headers = alice | {"Idempotency-Key": "fit-1"}
    assert (
        client.post("/v1/fits", json=spec, headers=fit_headers).json()
        == client.post("/v1/fits", json=spec, headers=fit_headers).json()
    )
