"""Evaluations of a given gain, answered at once."""

from robustlqr.experiments.problems import stable_system
from robustlqr.layers import dare_lqr


def test_evaluation_of_a_gain(client, alice):
    A, B = stable_system(2, 1, seed=0)
    K = dare_lqr(A, B, [[1.0, 0.0], [0.0, 1.0]], [[1.0]], 0.5)
    single = client.post(
        "/v1/evaluations",
        json={"K": K.K.tolist(), "A": A.tolist(), "B": B.tolist(), "sigma": 0.5},
        headers=alice,
    )
    assert single.status_code == 200, single.text
    body = single.json()
    assert (
        body["stable"]
        and abs(body["stationary_cost"] - float(K.cost)) < 1e-8
        and body["worst_case_bound"] is None
    )
    D = [[50.0, 0, 0], [0, 50.0, 0], [0, 0, 50.0]]
    robust = client.post(
        "/v1/evaluations",
        json={"K": K.K.tolist(), "A_bar": A.tolist(), "B_bar": B.tolist(), "D": D, "sigma": 0.5},
        headers=alice,
    )
    assert robust.json()["worst_case_bound"] >= body["stationary_cost"]
    bad = client.post("/v1/evaluations", json={"K": [[1.0]], "A": A.tolist(), "B": B.tolist()}, headers=alice)
    assert bad.status_code == 422 and bad.json()["errors"][0]["field"] == "K"
    unstable = client.post(
        "/v1/evaluations",
        json={"K": [[0.0, 0.0]], "A": [[1.5, 0], [0, 0.5]], "B": [[0.0], [1.0]]},
        headers=alice,
    )
    assert unstable.json()["stable"] is False and unstable.json()["stationary_cost"] is None
