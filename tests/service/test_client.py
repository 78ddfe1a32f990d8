"""The Python client (`rlqr_client`) against a running service (uvicorn and a worker as processes,
on SQLite: the client's part is the same on either database): the tour, batches, evaluations,
errors as exceptions, waiting; and where it finds its key."""

import io
import json
import subprocess
import sys
from pathlib import Path

import httpx
import numpy as np
import pytest
import scipy.io

from rlqr_client import (
    Client,
    Conflict,
    ConnectionFailed,
    FitCancelled,
    FitFailed,
    Invalid,
    KeyNotFound,
    NotFound,
    NoWorkerError,
    NoWorkerWarning,
    ProblemError,
    RateLimited,
    Unauthorized,
    Unavailable,
    resolve_key,
)
from rlqr_client.keys import config_key_file
from tests.service.client_service import (
    DOUBLE_INTEGRATOR,
    EXPERT_K,
    closed_port,
    double_integrator,
    running_service,
)


@pytest.fixture(scope="module")
def running(tmp_path_factory):
    with running_service(tmp_path_factory.mktemp("client")) as running:
        yield running


@pytest.fixture
def client(running):
    with Client(running.url, running.key, timeout=30) as client:
        yield client


@pytest.fixture
def dataset(client):
    return client.create_dataset("double integrator", double_integrator())


def dare(dataset, **more):
    return {"dataset_id": dataset["id"], "layer": "dare", "learn": ["A_bar", "B_bar"], "iterations": 4} | more


def test_the_tour_from_arrays_to_an_exported_controller(client, dataset, tmp_path):
    assert (dataset["n"], dataset["m"], dataset["trajectory_count"]) == (2, 1, 8)
    assert client.get_dataset(dataset["id"]) == dataset
    assert dataset["id"] in [d["id"] for d in client.list_datasets(limit=None)]

    fit = client.submit(spec=dare(dataset), name="tour", tags=["tour", "di"], notes="from the test")
    assert (fit["state"], fit["name"], fit["tags"], fit["notes"]) == (
        "queued",
        "tour",
        ["di", "tour"],
        "from the test",
    )
    done = client.wait(fit["id"], progress=True)
    assert done["state"] == "succeeded" and done["progress"] == {"iteration": 4, "total": 4, "phase": None}

    controller = client.controller(fit["id"])
    K = np.array(controller["K"])
    assert K.shape == (1, 2) and np.isfinite(K).all() and controller["partial"] is False
    A, B = DOUBLE_INTEGRATOR
    assert max(abs(np.linalg.eigvals(A + B @ K))) < 1  # it stabilises the true system
    assert np.linalg.norm(K - EXPERT_K) < 0.5 * np.linalg.norm(EXPERT_K)  # and is near the expert's
    assert controller["spectral_radius"] < 1

    npz = np.load(io.BytesIO(client.controller_bytes(fit["id"], "npz")))
    np.testing.assert_allclose(npz["K"], K, rtol=0, atol=0)
    mat = scipy.io.loadmat(client.export_controller(fit["id"], tmp_path / "controller.mat"))
    np.testing.assert_allclose(mat["K"], K, rtol=0, atol=0)
    as_json = json.loads(
        (client.export_controller(fit["id"], tmp_path / "k.data", format="json")).read_text()
    )
    assert as_json["K"] == controller["K"]
    with pytest.raises(ValueError, match="cannot tell the format"):
        client.export_controller(fit["id"], tmp_path / "controller.txt")

    metrics = client.metrics(fit["id"])
    assert [m["iteration"] for m in metrics] == [1, 2, 3, 4]
    assert all(np.isfinite(m["train_loss"]) for m in metrics)
    events = list(client.events(fit["id"]))
    assert events[-1] == {"event": "end", "data": {"state": "succeeded", "error": None}}
    assert client.loss_plot(fit["id"]).startswith(b"\x89PNG")

    assert [f["id"] for f in client.list_fits(tags=["tour"])] == [fit["id"]]
    assert fit["id"] in [f["id"] for f in client.list_fits(state="succeeded", dataset_id=dataset["id"])]
    assert client.list_fits(tags=["tour"], filters=["train_loss > 1e9"]) == []
    changed = client.update_fit(fit["id"], name="renamed", tags=["kept"])
    assert (changed["name"], changed["tags"], changed["notes"]) == ("renamed", ["kept"], "from the test")

    evaluation = client.evaluate(fit_id=fit["id"])
    assert evaluation["fit_id"] == fit["id"] and evaluation["stable"] is True
    assert evaluation["spectral_radius"] == pytest.approx(controller["spectral_radius"])
    on_truth = client.evaluate(K, A=A, B=B)  # arrays straight from NumPy
    assert on_truth["stable"] and on_truth["fit_id"] is None and on_truth["worst_case_bound"] is None
    assert [e["id"] for e in client.list_evaluations(fit["id"])] == [evaluation["id"]]
    assert client.get_evaluation(on_truth["id"])["spectral_radius"] == on_truth["spectral_radius"]

    client.delete_fit(fit["id"])
    with pytest.raises(NotFound):
        client.get_fit(fit["id"])


def test_fits_listed_by_several_tags_and_filters_at_once(client, dataset):
    """`tag` and `filter` repeated: fits with all of them (the client sends each as its own
    query parameter)."""
    tagged = client.submit(spec=dare(dataset, iterations=1), tags=["x", "y"])
    client.submit(spec=dare(dataset, iterations=1), tags=["x"])
    client.wait(tagged["id"], progress=False)
    assert [f["id"] for f in client.list_fits(tags=["x", "y"])] == [tagged["id"]]
    both = client.list_fits(tags=["x", "y"], filters=["train_loss >= 0", "spec.iterations = 1"])
    assert [f["id"] for f in both] == [tagged["id"]]


def test_a_sweep_its_summary_and_labels(client, dataset):
    created = client.create_batch(
        spec=dare(dataset, iterations=2), sweep={"seed": [0, 1]}, name="seeds", tags=["sw"]
    )
    batch = client.wait_batch(created["id"], progress=False, timeout=120)
    assert batch["counts"]["succeeded"] == 2 and batch["fit_count"] == 2
    summary = client.batch_summary(created["id"], best_by="validation_loss")
    assert summary["swept"] == ["seed"] and {r["fit_id"] for r in summary["rows"]} == set(created["fit_ids"])
    best = min(summary["rows"], key=lambda row: row["validation_loss"])
    assert summary["best_fit_id"] == best["fit_id"]
    assert all(np.isfinite(row["K"]).all() and row["iterations"] == 2 for row in summary["rows"])
    csv = client.batch_summary_csv(created["id"]).splitlines()
    assert csv[0].startswith("fit_id,") and len(csv) == 3
    assert client.update_batch(created["id"], notes="two seeds")["notes"] == "two seeds"
    assert [b["id"] for b in client.list_batches(tags=["sw"])] == [created["id"]]
    assert client.get_batch(created["id"])["name"] == "seeds"
    with pytest.raises(Invalid) as invalid:
        client.batch_summary(created["id"], best_by="nonsense")
    assert invalid.value.fields == ["best_by"]


def test_errors_are_exceptions_carrying_the_problem(client, running, dataset):
    with pytest.raises(NotFound) as missing:
        client.get_fit("fit_missing")
    assert missing.value.status == 404 and missing.value.problem["status"] == 404
    assert str(missing.value) == "404 Not found: no fit fit_missing"

    with pytest.raises(Invalid) as invalid:
        client.submit(dataset["id"], iterations=-1, layer="nonsense")
    assert invalid.value.status == 422 and sorted(invalid.value.fields) == ["iterations", "layer"]
    assert "\n" not in str(invalid.value) and "iterations" in str(invalid.value)

    with pytest.raises(Unauthorized) as refused, Client(running.url, "not-a-key") as stranger:
        stranger.list_fits()
    assert refused.value.status == 401

    done = client.wait(client.submit(spec=dare(dataset, iterations=1))["id"], progress=False)
    with pytest.raises(Conflict):
        client.cancel_fit(done["id"])

    port = closed_port()
    with pytest.raises(ConnectionFailed) as unreachable, Client(f"http://127.0.0.1:{port}", "k") as nowhere:
        nowhere.list_datasets()
    assert str(unreachable.value) == f"cannot reach http://127.0.0.1:{port}: connection refused"


def test_a_failed_fit_raises_with_its_error_and_a_cancelled_one_too(client, dataset):
    infeasible = {"D": (0.01 * np.eye(3)).tolist()}
    fit = client.submit(dataset["id"], layer="robust", init=infeasible, iterations=2)
    with pytest.raises(FitFailed) as failed:
        client.wait(fit["id"], progress=False)
    assert failed.value.fit["state"] == "failed" and "infeasible" in failed.value.error
    assert str(failed.value).startswith("the fit failed: ")

    fit = client.submit(spec=dare(dataset, iterations=10_000), priority=-100)
    client.cancel_fit(fit["id"])
    with pytest.raises(FitCancelled) as cancelled:
        client.wait(fit["id"], progress=False)
    assert cancelled.value.fit["state"] == "cancelled"


def test_a_fit_no_worker_takes_warns_then_times_out(client, running, dataset):
    with running.without_worker():
        fit = client.submit(spec=dare(dataset))
        with pytest.warns(NoWorkerWarning, match="no worker seems to be taking fits"):
            with pytest.raises(NoWorkerError, match="still queued") as timed_out:
                client.wait(fit["id"], progress=False, timeout=1.5, no_worker_warning_after=0.5)
        assert isinstance(timed_out.value, TimeoutError) and timed_out.value.fit["state"] == "queued"
        client.cancel_fit(fit["id"])


TOUR = Path(__file__).parents[2] / "examples" / "tour.py"


def test_the_example_tour_runs(running, tmp_path):
    environment = running.environment(RLQR_URL=running.url, RLQR_KEY=running.key)
    shown = subprocess.run(
        [sys.executable, str(TOUR)],
        capture_output=True,
        text=True,
        env=environment,
        cwd=tmp_path,
        timeout=180,
    )
    assert shown.returncode == 0, shown.stderr
    assert "learned K = [[" in shown.stdout and "1 evaluation(s) stored for the fit" in shown.stdout
    relative_error = float(shown.stdout.split("|K - K*| / |K*| = ")[1].split()[0])
    assert relative_error < 0.2
    assert "K" in scipy.io.loadmat(tmp_path / "tour-controller.mat")


# -- without a service -------------------------------------------------------------------------


def answering(*responses: httpx.Response) -> httpx.MockTransport:
    """A transport answering each request with the next of `responses`."""
    queue = list(responses)
    return httpx.MockTransport(lambda request: queue.pop(0))


def test_a_number_json_cannot_carry_is_refused_naming_its_entry_before_anything_is_sent():
    sent = []
    transport = httpx.MockTransport(lambda request: sent.append(request) or httpx.Response(201, json={}))
    states, actions = np.zeros((4, 2)), np.zeros((3, 1))
    broken = actions.copy()
    broken[2, 0] = np.nan
    with Client("http://rlqr.test", "k", transport=transport) as client:
        with pytest.raises(Invalid) as raised:
            client.create_dataset("runs", [(states, actions), (states, broken)])
        with pytest.raises(Invalid, match=r"K\[0\]\[1\]"):
            client.evaluate(K=[[0.0, float("inf")]], A=[[0.5, 0.0], [0.0, 0.5]], B=[[1.0], [0.0]])
    assert raised.value.status == 422
    assert raised.value.errors == [
        {"field": "trajectories[1].actions[2][0]", "message": "Input should be a finite number"}
    ]
    assert "trajectories[1].actions[2][0] is nan" in str(raised.value)
    assert sent == []


def test_rate_limits_and_answers_that_are_not_problems():
    limited = httpx.Response(
        429, headers={"Retry-After": "0"}, json={"title": "Too many", "detail": "slow down"}
    )
    ok = httpx.Response(200, json={"id": "fit_1"})
    with Client("http://rlqr.test", "k", transport=answering(limited, ok)) as client:
        assert client.get_fit("fit_1") == {"id": "fit_1"}  # a GET is tried again after Retry-After
    with Client("http://rlqr.test", "k", transport=answering(limited)) as client:
        with pytest.raises(RateLimited) as raised:
            client.cancel_fit("fit_1")  # a POST is not
    assert raised.value.retry_after == 0 and raised.value.detail == "slow down"
    gateway = httpx.Response(502, text="<html><body>Bad gateway</body></html>")
    with Client("http://rlqr.test", "k", transport=answering(gateway)) as client:
        with pytest.raises(ProblemError) as raised_502:
            client.list_fits()
    assert raised_502.value.status == 502 and "Bad gateway" in str(raised_502.value)
    busy = httpx.Response(
        503, headers={"Retry-After": "2"}, json={"title": "Busy", "detail": "database busy"}
    )
    with Client("http://rlqr.test", "k", transport=answering(busy)) as client:
        with pytest.raises(Unavailable) as raised_503:
            client.delete_fit("fit_1")
    assert raised_503.value.retry_after == 2


@pytest.fixture
def nowhere(tmp_path, monkeypatch):
    """No key in the environment, a temporary home and config directory, the working directory empty."""
    for name in ("RLQR_KEY", "RLQR_KEY_FILE", "RLQR_URL"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_the_key_is_looked_up_in_order(nowhere, monkeypatch):
    with pytest.raises(KeyNotFound, match="no API key") as none:
        resolve_key()
    assert str(nowhere / "config" / "rlqr" / "key") in str(none.value)

    (nowhere / "rlqr-default.key").write_text("from-serve\n")
    assert resolve_key() == "from-serve"
    assert config_key_file() == nowhere / "config" / "rlqr" / "key"
    config_key_file().parent.mkdir(parents=True)
    config_key_file().write_text("  from-config  \n")
    assert resolve_key() == "from-config"
    (nowhere / "named.key").write_text("from-named-file")
    monkeypatch.setenv("RLQR_KEY_FILE", str(nowhere / "named.key"))
    assert resolve_key() == "from-named-file"
    monkeypatch.setenv("RLQR_KEY", "from-environment")
    assert resolve_key() == "from-environment"
    (nowhere / "given.key").write_text("from-given-file")
    assert resolve_key(key_file=nowhere / "given.key") == "from-given-file"
    assert resolve_key("from-argument", key_file=nowhere / "given.key") == "from-argument"

    monkeypatch.delenv("RLQR_KEY")
    monkeypatch.setenv("RLQR_KEY_FILE", str(nowhere / "missing.key"))
    with pytest.raises(KeyNotFound, match="missing.key"):  # named, so not skipped
        resolve_key()
    (nowhere / "empty.key").write_text("\n")
    with pytest.raises(KeyNotFound, match="is empty"):
        resolve_key(key_file=nowhere / "empty.key")


def test_a_client_without_arguments_uses_the_environment(nowhere, monkeypatch):
    monkeypatch.setenv("RLQR_URL", "http://rlqr.test:9000/")
    monkeypatch.setenv("RLQR_KEY", "environment-key")
    seen = []

    def record(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        return httpx.Response(200, json={"items": [], "next_page_token": None})

    with Client(transport=httpx.MockTransport(record)) as client:
        assert client.list_fits(tags=["a", "b"], filters=["train_loss < 1"], sort="-name") == []
    assert str(seen[0].url).startswith("http://rlqr.test:9000/v1/fits?")
    assert seen[0].url.params.get_list("tag") == ["a", "b"] and seen[0].url.params["sort"] == "-name"
    assert seen[0].headers["Authorization"] == "Bearer environment-key"
