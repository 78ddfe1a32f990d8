"""Keys and tenants: every route needs a valid key, a tenant sees only its own, revoked keys are refused."""


def test_every_route_needs_a_valid_key(client):
    for response in (
        client.get("/v1/datasets"),
        client.get("/v1/fits", headers={"Authorization": "Bearer nope"}),
    ):
        assert response.status_code == 401
        assert response.headers["content-type"].startswith("application/problem+json")
        assert response.json()["status"] == 401 and response.headers["www-authenticate"] == "Bearer"


def test_tenants_see_only_their_own(client, alice, bob, expert_payload):
    dataset = client.post("/v1/datasets", json=expert_payload, headers=alice).json()
    fit = client.post(
        "/v1/fits",
        json={"dataset_id": dataset["id"], "layer": "dare", "learn": ["A_bar", "B_bar"]},
        headers=alice,
    ).json()
    assert client.get(f"/v1/datasets/{dataset['id']}", headers=bob).status_code == 404
    assert client.get(f"/v1/fits/{fit['id']}", headers=bob).status_code == 404
    assert client.post(f"/v1/fits/{fit['id']}/cancel", headers=bob).status_code == 404
    assert (
        client.post("/v1/fits", json={"dataset_id": dataset["id"], "layer": "dare"}, headers=bob).status_code
        == 404
    )
    assert client.get("/v1/fits", headers=bob).json()["items"] == []


def test_keys_are_listed_by_prefix_and_a_revoked_key_is_refused_at_once(client, alice, database):
    from app.core.security import list_keys, revoke_key

    key = alice["Authorization"].removeprefix("Bearer ")
    assert client.get("/v1/datasets", headers=alice).status_code == 200
    with database.session() as session:
        listed = list_keys(session)
        assert [(tenant, prefix) for tenant, prefix, _, revoked in listed] == [("alice", key[:12])]
        assert all(key not in " ".join(map(str, row)) for row in listed)
        revoke_key(session, key[:12])
    assert client.get("/v1/datasets", headers=alice).status_code == 401
