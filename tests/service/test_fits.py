"""Fits over the API: queued, run by a worker, read back; failures, cancellation, events, the plot."""

import io

import numpy

from worker.main import run_worker


def test_a_fit_is_queued_run_by_a_worker_and_read_back(client, alice, settings, expert_payload):
    dataset = client.post("/v1/datasets", json=expert_payload, headers=alice).json()
    truth = expert_payload["ground_truth"]
    spec = {
        "dataset_id": dataset["id"],
        "layer": "robust",
        "learn": ["D"],
        "known": {name: truth[name] for name in ("A_bar", "B_bar", "sigma", "Q", "R")},
        "loss": "action",
        "iterations": 6,
    }
    queued = client.post("/v1/fits", json=spec, headers=alice)
    assert queued.status_code == 202, queued.text
    fit = queued.json()
    assert fit["state"] == "queued" and queued.headers["location"] == f"/v1/fits/{fit['id']}"
    assert fit["progress"] == {"iteration": 0, "total": 6, "phase": None}
    assert client.get(f"/v1/fits/{fit['id']}/controller", headers=alice).status_code == 409

    run_worker(settings, once=True)

    done = client.get(f"/v1/fits/{fit['id']}", headers=alice).json()
    assert done["state"] == "succeeded" and done["attempts"] == 1 and done["progress"]["iteration"] == 6
    controller = client.get(f"/v1/fits/{fit['id']}/controller", headers=alice).json()
    assert len(controller["K"]) == 1 and len(controller["K"][0]) == 2
    assert controller["worst_case_cost"] > 0 and controller["validation_cost"] > 0
    assert controller["spectral_radius"] < 1
    # How the training went, as docs/fitting.md names it.
    assert 1 <= controller["best_iteration"] <= 6
    assert controller["steps_shortened"] >= 0 and controller["steps_rejected"] >= 0
    # The identification and the baselines are stored and served beside the gain. The synthetic
    # expert's actions are exactly K x: the data do not identify [A, B], and the result says so.
    identification = controller["identification"]
    assert identification["samples"] > 0 and identification["sigma_hat"] > 0
    assert identification["rank"] == 2 and not identification["identifiable"]
    assert "not_identifiable" in {warning["code"] for warning in controller["warnings"]}
    assert len(identification["D_hat"]) == 3 and controller["D_shrink_factor"] >= 1
    cloning = controller["baselines"]["behaviour_cloning"]
    assert len(cloning["K"][0]) == 2 and 0 <= cloning["action_error"] <= controller["action_error"] + 1
    assert controller["action_error_on"] == "validation"
    # Every candidate gain judged on the data's confidence set, the same draws for each.
    robustness = controller["robustness"]
    assert robustness["set"]["kind"] == "confidence" and robustness["samples"] == 200
    names = [c["name"] for c in robustness["candidates"]]
    assert names == ["learned", "behaviour_cloning", "identified_lqr", "set_robust", "expert"]
    assert robustness["recommended"] in names[:-1] and robustness["recommendation_reason"]
    learned = robustness["candidates"][0]
    assert learned["K"] == controller["K"] and learned["action_error"] == controller["action_error"]
    assert 0 <= learned["stable_fraction"] <= 1 and learned["true_stable"] is not None
    metrics = client.get(f"/v1/fits/{fit['id']}/metrics", headers=alice).json()["items"]
    assert [m["iteration"] for m in metrics] == list(range(1, 7))
    assert client.get("/v1/fits?state=succeeded", headers=alice).json()["items"][0]["id"] == fit["id"]


def test_a_failing_fit_fails_with_its_message_and_the_worker_goes_on(client, alice, settings, expert_payload):
    dataset = client.post("/v1/datasets", json=expert_payload, headers=alice).json()
    truth = expert_payload["ground_truth"]
    known = {name: truth[name] for name in ("A_bar", "B_bar", "sigma", "Q", "R")}
    infeasible = {
        "dataset_id": dataset["id"],
        "layer": "robust",
        "learn": ["D"],
        "known": known,
        "init": {"D": [[0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]]},
        "iterations": 3,
    }
    fine = {"dataset_id": dataset["id"], "layer": "dare", "learn": ["A_bar", "B_bar"], "iterations": 3}
    bad = client.post("/v1/fits", json=infeasible, headers=alice).json()
    good = client.post("/v1/fits", json=fine, headers=alice).json()
    run_worker(settings, once=True)
    failed = client.get(f"/v1/fits/{bad['id']}", headers=alice).json()
    assert failed["state"] == "failed" and "infeasible" in failed["error"]
    assert client.get(f"/v1/fits/{good['id']}", headers=alice).json()["state"] == "succeeded"


def test_cancel_a_queued_fit_and_spec_errors(client, alice, expert_payload):
    dataset = client.post("/v1/datasets", json=expert_payload, headers=alice).json()
    spec = {"dataset_id": dataset["id"], "layer": "dare", "learn": ["A_bar", "B_bar"]}
    fit = client.post("/v1/fits", json=spec, headers=alice).json()
    assert client.post(f"/v1/fits/{fit['id']}/cancel", headers=alice).json()["state"] == "cancelled"
    # The minimal spec runs: it learns what the layer needs, with the documented defaults.
    response = client.post("/v1/fits", json={"dataset_id": dataset["id"], "layer": "dare"}, headers=alice)
    assert response.status_code == 202
    stored = response.json()["spec"]
    assert stored["learn"] == ["A_bar", "B_bar"] and stored["loss"] == "action"
    assert stored["optimizer"]["name"] == "adam" and stored["confidence"] == 0.95
    wrong_shape = {
        "dataset_id": dataset["id"],
        "layer": "robust",
        "learn": ["D"],
        "known": {"A_bar": [[0.5]], "B_bar": [[1.0]], "sigma": 0.1},
    }
    response = client.post("/v1/fits", json=wrong_shape, headers=alice)
    assert response.status_code == 422 and response.json()["errors"][0]["field"] == "known.A_bar"
    response = client.post("/v1/fits", json={"dataset_id": dataset["id"], "layer": "warp"}, headers=alice)
    assert response.status_code == 422 and response.json()["errors"][0]["field"] == "layer"
    response = client.post("/v1/fits", json={"layer": "dare"}, headers=alice)
    assert response.status_code == 422 and response.json()["errors"][0]["field"] == "dataset_id"


def test_events_stream_until_the_end_and_the_plot_is_a_png(client, alice, settings, expert_payload):
    dataset = client.post("/v1/datasets", json=expert_payload, headers=alice).json()
    spec = {"dataset_id": dataset["id"], "layer": "dare", "learn": ["A_bar", "B_bar"], "iterations": 5}
    fit = client.post("/v1/fits", json=spec, headers=alice).json()
    run_worker(settings, once=True)
    with client.stream("GET", f"/v1/fits/{fit['id']}/events", headers=alice) as response:
        assert response.headers["content-type"].startswith("text/event-stream")
        text = "".join(response.iter_text())
    retry, *events = [block for block in text.split("\n\n") if block]
    assert retry == "retry: 2000"  # when a browser connects again, should the stream be cut
    assert events[-1].startswith("event: end") and '"state": "succeeded"' in events[-1]
    assert '"iteration": 5' in events[0]
    png = client.get(f"/v1/fits/{fit['id']}/plot.png", headers=alice)
    assert png.status_code == 200 and png.content[:4] == b"\x89PNG"


def test_a_fit_on_a_named_set_reports_its_candidates_there_and_its_data_checks(
    client, alice, settings, expert_payload
):
    dataset = client.post("/v1/datasets", json=expert_payload, headers=alice).json()
    spec = {
        "dataset_id": dataset["id"],
        "layer": "dare",
        "iterations": 4,
        "action_delay": 1,
        "robustness": {
            "set": {"kind": "relative", "A": 0.05, "B": 0.1},
            "samples": 50,
            "objective": "guarantee",
        },
    }
    fit = client.post("/v1/fits", json=spec, headers=alice).json()
    assert fit["spec"]["robustness"]["set"] == {"kind": "relative", "A": 0.05, "B": 0.1}
    run_worker(settings, once=True)
    controller = client.get(f"/v1/fits/{fit['id']}/controller", headers=alice).json()
    robustness = controller["robustness"]
    assert robustness["set"]["kind"] == "relative" and robustness["set"]["relative"] == {"A": 0.05, "B": 0.1}
    assert robustness["set"]["sampled_on"] == "the box" and robustness["samples"] == 50
    assert robustness["objective"] == "guarantee"
    checks = controller["data_checks"]
    assert checks["action_delay"] == 1 and set(checks) >= {
        "saturated_actions",
        "delayed_expert",
        "noisy_states",
    }
    exported = client.get(f"/v1/fits/{fit['id']}/controller?format=npz", headers=alice)
    arrays = numpy.load(io.BytesIO(exported.content))
    chosen = next(c for c in robustness["candidates"] if c["name"] == robustness["recommended"])
    assert str(arrays["recommended"]) == robustness["recommended"]
    assert numpy.allclose(arrays["K_recommended"], chosen["K"])
