"""Controller views over the API: the analysis of a fit's closed loop and its plots."""

import io
import math

import matplotlib.image
import numpy as np
import pytest
import torch
from sqlalchemy import select

from app.models import Fit, FitResult, FitState
from app.services.analysis import MAX_HORIZON, MAX_SAMPLES, MAX_WORK
from app.services.pyplot_lock import log_scale, one_at_a_time, power_of_ten
from robustlqr.experiments.systems import double_integrator, expert_demonstrations
from robustlqr.imitation import demonstrations, synthetic_expert
from worker.main import run_worker

KINDS = ("losses", "model_errors", "response", "poles")


@pytest.fixture(scope="module")
def double_integrator_payload():
    """The double integrator's LQR expert (Q = R = I) in 12 noisy demonstrations, with its ground
    truth: the true model, a small set around it, and the expert's gain."""
    system = double_integrator()
    trajectories = expert_demonstrations(system, count=12, horizon=30)
    return {
        "name": "double integrator",
        "trajectories": [{"states": t.states.tolist(), "actions": t.actions.tolist()} for t in trajectories],
        "ground_truth": {
            "A_bar": system.A.tolist(),
            "B_bar": system.B.tolist(),
            "D": (1e4 * torch.eye(3, dtype=torch.float64)).tolist(),
            "sigma": 0.02,
            "K": system.expert_gain().tolist(),
        },
    }


def succeeded_fit(client, headers, settings, payload) -> str:
    dataset = client.post("/v1/datasets", json=payload, headers=headers)
    assert dataset.status_code == 201, dataset.text
    spec = {"dataset_id": dataset.json()["id"], "layer": "dare", "iterations": 3}
    fit = client.post("/v1/fits", json=spec, headers=headers).json()
    run_worker(settings, once=True)
    assert client.get(f"/v1/fits/{fit['id']}", headers=headers).json()["state"] == "succeeded"
    return fit["id"]


def eigenvalues(A, B, K) -> list[complex]:
    values = np.linalg.eigvals(np.array(A) + np.array(B) @ np.array(K))
    return sorted(values.tolist(), key=lambda z: (-abs(z), z.imag))


def as_complex(pairs) -> list[complex]:
    assert all(len(pair) == 2 for pair in pairs)
    return sorted((complex(re, im) for re, im in pairs), key=lambda z: (-abs(z), z.imag))


def test_the_analysis_of_a_fit_is_its_closed_loop_on_its_model_the_set_and_beside_the_expert(
    client, alice, settings, double_integrator_payload
):
    fit_id = succeeded_fit(client, alice, settings, double_integrator_payload)
    controller = client.get(f"/v1/fits/{fit_id}/controller", headers=alice).json()
    response = client.get(f"/v1/fits/{fit_id}/analysis", headers=alice)
    assert response.status_code == 200, response.text
    result = response.json()
    K, A_bar, B_bar = controller["K"], controller["A_bar"], controller["B_bar"]
    assert result["fit_id"] == fit_id and result["layer"] == "dare" and result["partial"] is False
    assert result["K"] == K and result["horizon"] == 50
    # The poles are those of A_bar + B_bar K (numpy's), largest first; the radius is the controller's.
    poles = as_complex(result["poles"])
    assert poles == pytest.approx(eigenvalues(A_bar, B_bar, K), abs=1e-12)
    assert abs(complex(*result["poles"][0])) == pytest.approx(result["spectral_radius"], rel=1e-12)
    assert result["spectral_radius"] == pytest.approx(controller["spectral_radius"], rel=1e-9)
    assert result["stable"] is True and result["spectral_radius"] < 1

    # The responses on the fit's model, against an explicit loop.
    F = np.array(A_bar) + np.array(B_bar) @ np.array(K)
    initial, steps = result["responses"]["initial_state"], result["responses"]["input_step"]
    assert [s["index"] for s in initial] == [0, 1] and [s["index"] for s in steps] == [0]
    for i, series in enumerate(initial):
        x, expected = np.eye(2)[i], []
        for _ in range(51):
            expected.append(float(np.linalg.norm(x)))
            x = F @ x
        assert series["nominal"] == pytest.approx(expected, rel=1e-9, abs=1e-15)
        assert len(series["nominal_input"]) == 50
        assert series["nominal_input"][0] == pytest.approx(abs(K[0][i]), rel=1e-12)
    step = steps[0]
    assert step["nominal"][0] == 0 and step["nominal_input"][0] == pytest.approx(1.0)
    x = np.zeros(2)
    for _ in range(50):
        x = F @ x + np.array(B_bar)[:, 0]
    assert step["nominal"][-1] == pytest.approx(float(np.linalg.norm(x)), rel=1e-9)

    # The spread over 100 sampled models (a small set: close to the nominal loop), ordered bands.
    spread = result["spread"]
    assert spread["samples"] == 100 and spread["seed"] == 0
    assert 0 <= spread["fraction_stable"] <= 1
    assert spread["spectral_radius_min"] <= spread["spectral_radius_median"] <= spread["spectral_radius_max"]
    for series in [*initial, *steps]:
        assert len(series["p5"]) == len(series["p50"]) == len(series["p95"]) == 51
        assert all(a <= b <= c for a, b, c in zip(series["p5"], series["p50"], series["p95"], strict=True))

    # The expert: the dataset's K*, the relative error |K - K*| / |K*|, the true loop's poles.
    truth = double_integrator_payload["ground_truth"]
    expert = result["expert"]
    assert expert["K_expert"][0] == pytest.approx(truth["K"][0], rel=1e-15)
    error = np.linalg.norm(np.array(K) - np.array(truth["K"])) / np.linalg.norm(truth["K"])
    assert isinstance(expert["relative_error"], float) and math.isfinite(expert["relative_error"])
    assert expert["relative_error"] == pytest.approx(float(error), rel=1e-9)
    assert expert["relative_error"] < 0.2  # 3 iterations from the identified model's gain
    assert as_complex(expert["expert_poles"]) == pytest.approx(
        eigenvalues(truth["A_bar"], truth["B_bar"], truth["K"]), abs=1e-12
    )
    assert as_complex(expert["poles_on_true_model"]) == pytest.approx(
        eigenvalues(truth["A_bar"], truth["B_bar"], K), abs=1e-12
    )
    assert expert["spectral_radius_on_true_model"] == pytest.approx(
        abs(as_complex(expert["poles_on_true_model"])[0]), rel=1e-12
    )

    # Deterministic (the same sampled models every call), and bounded by the query.
    assert client.get(f"/v1/fits/{fit_id}/analysis", headers=alice).json() == result
    small = client.get(f"/v1/fits/{fit_id}/analysis?samples=7&horizon=5", headers=alice).json()
    assert small["spread"]["samples"] == 7 and small["horizon"] == 5
    assert len(small["responses"]["initial_state"][0]["p95"]) == 6
    assert small["responses"]["initial_state"][0]["nominal"] == initial[0]["nominal"][:6]

    # Every plot is a PNG that decodes.
    for kind in KINDS:
        png = client.get(f"/v1/fits/{fit_id}/plots/{kind}.png", headers=alice)
        assert png.status_code == 200, (kind, png.text)
        assert png.headers["content-type"] == "image/png" and png.content[:8] == b"\x89PNG\r\n\x1a\n"
        image = matplotlib.image.imread(io.BytesIO(png.content), format="png")
        assert image.ndim == 3 and image.shape[0] > 100 and image.shape[1] > 100
    wide = client.get(f"/v1/fits/{fit_id}/plots/response.png?samples=3&horizon=400", headers=alice)
    assert wide.status_code == 200 and wide.content[:4] == b"\x89PNG"


def test_without_ground_truth_there_is_no_expert_and_without_D_no_spread(
    client, alice, settings, database, double_integrator_payload
):
    payload = {key: value for key, value in double_integrator_payload.items() if key != "ground_truth"}
    fit_id = succeeded_fit(client, alice, settings, payload)
    result = client.get(f"/v1/fits/{fit_id}/analysis", headers=alice).json()
    assert result["expert"] is None and result["spread"]["samples"] == 100
    # No ground truth, no model errors: the plot says so, and is still a PNG.
    assert all(
        not m["model_losses"] for m in client.get(f"/v1/fits/{fit_id}/metrics", headers=alice).json()["items"]
    )
    png = client.get(f"/v1/fits/{fit_id}/plots/model_errors.png", headers=alice)
    assert png.status_code == 200 and png.content[:4] == b"\x89PNG"

    # A result without D (as stored before D was kept): the nominal views only.
    with database.session() as session:
        stored = session.scalar(select(FitResult).where(FitResult.fit_id == fit_id))
        stored.parameters = {k: v for k, v in stored.parameters.items() if k != "D"}
        session.commit()
    result = client.get(f"/v1/fits/{fit_id}/analysis", headers=alice).json()
    assert result["spread"] is None and len(result["poles"]) == 2
    series = result["responses"]["initial_state"][0]
    assert series["p5"] is None and series["p50"] is None and series["p95"] is None
    assert len(series["nominal"]) == 51
    for kind in ("response", "poles"):
        png = client.get(f"/v1/fits/{fit_id}/plots/{kind}.png", headers=alice)
        assert png.status_code == 200 and png.content[:4] == b"\x89PNG"

    # A cancelled fit's partial controller has its views too, marked partial.
    with database.session() as session:
        session.get(Fit, fit_id).state = FitState.CANCELLED
        session.scalar(select(FitResult).where(FitResult.fit_id == fit_id)).partial = True
        session.commit()
    partial = client.get(f"/v1/fits/{fit_id}/analysis", headers=alice).json()
    assert partial["partial"] is True and partial["poles"] == result["poles"]


def test_another_tenants_fit_is_not_found_a_queued_one_has_no_views_and_bad_queries_are_422(
    client, alice, bob, settings, double_integrator_payload
):
    fit_id = succeeded_fit(client, alice, settings, double_integrator_payload)
    for path in (f"/v1/fits/{fit_id}/analysis", *(f"/v1/fits/{fit_id}/plots/{kind}.png" for kind in KINDS)):
        response = client.get(path, headers=bob)
        assert response.status_code == 404, path
        assert response.headers["content-type"].startswith("application/problem+json")
    assert client.get("/v1/fits/fit_nonexistent/analysis", headers=alice).status_code == 404

    dataset_id = client.get(f"/v1/fits/{fit_id}", headers=alice).json()["dataset_id"]
    queued = client.post("/v1/fits", json={"dataset_id": dataset_id, "layer": "dare"}, headers=alice).json()
    for path in (f"/v1/fits/{queued['id']}/analysis", f"/v1/fits/{queued['id']}/plots/response.png"):
        response = client.get(path, headers=alice)
        assert response.status_code == 409 and "queued" in response.json()["detail"], path
    assert client.get(f"/v1/fits/{queued['id']}/plots/poles.png", headers=alice).status_code == 409
    # The loss curves and model errors exist for any fit (empty ones so far).
    for kind in ("losses", "model_errors"):
        png = client.get(f"/v1/fits/{queued['id']}/plots/{kind}.png", headers=alice)
        assert png.status_code == 200 and png.content[:4] == b"\x89PNG", kind

    for query, field in (
        ("plots/bode.png", "kind"),
        ("analysis?samples=0", "samples"),
        ("analysis?samples=201", "samples"),
        ("analysis?horizon=0", "horizon"),
        ("analysis?horizon=501", "horizon"),
        ("analysis?samples=many", "samples"),
        ("analysis?seed=3", "seed"),
        ("plots/response.png?samples=500", "samples"),
    ):
        response = client.get(f"/v1/fits/{fit_id}/{query}", headers=alice)
        assert response.status_code == 422, (query, response.text)
        assert response.json()["errors"][0]["field"] == field, query
    assert client.get(f"/v1/fits/{fit_id}/analysis", headers={}).status_code == 401


def test_the_service_functions_check_their_bounds_too(
    client, alice, settings, database, double_integrator_payload
):
    from app.models import Tenant
    from app.services import analysis
    from app.services.errors import InvalidError

    fit_id = succeeded_fit(client, alice, settings, double_integrator_payload)
    with database.session() as session:
        tenant = session.scalar(select(Tenant).where(Tenant.name == "alice"))
        out = analysis.of_fit(session, tenant, fit_id, samples=5, horizon=3)
        assert out.spread is not None and out.spread.samples == 5 and out.horizon == 3
        assert analysis.plot(session, tenant, fit_id, analysis.PlotKind.POLES)[:4] == b"\x89PNG"
        for keywords, field in (({"samples": 201}, "samples"), ({"horizon": 0}, "horizon")):
            with pytest.raises(InvalidError) as error:
                analysis.of_fit(session, tenant, fit_id, **keywords)
            assert error.value.field == field


def test_plots_drawn_from_many_threads_at_once_are_all_whole():
    """pyplot is not thread-safe; requests draw in a thread pool (`pyplot_lock.one_at_a_time`)."""
    from concurrent.futures import ThreadPoolExecutor
    from types import SimpleNamespace

    from app.services import analysis, fits

    fit = SimpleNamespace(id="fit_x", layer="robust", state="running")
    rows = [
        SimpleNamespace(
            iteration=i,
            train_loss=1.0 / i,
            validation_loss=2.0 / i,
            model_losses={"A_bar": 0.5 / i, "$\\mathrm{K}$": 0.1 / i},
        )
        for i in range(1, 40)
    ]

    def draw(i: int) -> bytes:
        return (fits.loss_plot if i % 2 else analysis.model_error_plot)(fit, rows)

    with ThreadPoolExecutor(8) as pool:
        drawn = list(pool.map(draw, range(32)))
    assert all(png.startswith(b"\x89PNG\r\n\x1a\n") for png in drawn)
    assert len({png for i, png in enumerate(drawn) if i % 2}) == 1  # the same plot, drawn alike


@pytest.mark.parametrize(
    "label", ["$x^$", "$\\foo$", "$" + "\\sqrt{" * 25 + "x" + "}" * 25 + "$", "50% $5 & $6"]
)
def test_what_users_typed_is_drawn_as_plain_text_and_no_figure_outlives_its_drawing(label):
    import matplotlib.pyplot as plt

    @one_at_a_time
    def titled() -> bytes:
        figure, axis = plt.subplots()
        axis.plot([0, 1], [0, 1], label=label)
        axis.set_title(label)
        axis.legend()
        buffer = io.BytesIO()
        figure.savefig(buffer, format="png")
        return buffer.getvalue()

    @one_at_a_time
    def failing() -> None:
        plt.subplots()
        raise RuntimeError("the drawing failed half-way")

    assert titled().startswith(b"\x89PNG")  # mathtext would raise on the first three
    with pytest.raises(RuntimeError):
        failing()
    assert plt.get_fignums() == []


@pytest.mark.parametrize("scale", [{"scale": "log"}, {"scale": "symlog", "linthresh": 1e-3}])
def test_log_scales_are_labelled_in_plain_text(scale):
    """matplotlib's log tick labels are mathtext, shown raw ($\\mathdefault{10^{0}}$) with
    mathtext off: the plots label their decades themselves."""
    import matplotlib.pyplot as plt

    @one_at_a_time
    def labels() -> list[str]:
        figure, axis = plt.subplots()
        axis.plot([1, 2, 3], [1e-3, 1.0, 1e2] if scale["scale"] == "log" else [-10.0, 0.0, 1e3])
        log_scale(axis, **scale)
        figure.canvas.draw()
        return [label.get_text() for label in axis.get_yticklabels()]

    drawn = [text for text in labels() if text]
    assert drawn and not any("$" in text or "\\" in text for text in drawn)
    assert "10\u2070" in drawn and (
        "10\u207b\u00b3" in drawn if scale["scale"] == "log" else "10\u00b3" in drawn
    )
    assert power_of_ten(1e-3) == "10\u207b\u00b3" and power_of_ten(-100.0) == "-10\u00b2"
    assert power_of_ten(0.0) == "0" and power_of_ten(3e-3) == ""


def test_samples_and_horizon_are_bounded_together_by_the_fits_size(client, alice, settings):
    n = m = 12
    system = synthetic_expert(n, m, seed=1, D_range=(2000.0, 4000.0))
    trajectories = demonstrations(system, 30, 20, torch.Generator().manual_seed(0))
    payload = {
        "name": "wide",
        "trajectories": [{"states": t.states.tolist(), "actions": t.actions.tolist()} for t in trajectories],
        "ground_truth": system.as_dict(),
    }
    fit = succeeded_fit(client, alice, settings, payload)
    most = MAX_WORK // ((n + m) * n * n)  # of (samples + 1) x horizon, at this size
    assert most < (MAX_SAMPLES + 1) * MAX_HORIZON  # the bound bites within the separate limits
    within = {"samples": 200, "horizon": most // 201}
    assert client.get(f"/v1/fits/{fit}/analysis", params=within, headers=alice).status_code == 200
    past = {"samples": 200, "horizon": most // 201 + 1}
    for path in ("analysis", "plots/response.png", "plots/poles.png"):
        refused = client.get(f"/v1/fits/{fit}/{path}", params=past, headers=alice)
        assert refused.status_code == 422 and refused.json()["errors"][0]["field"] == "samples", refused.text
        assert f"at most {most} for this fit's n = 12, m = 12" in refused.json()["detail"]
    small = client.get(  # many samples on a short horizon
        f"/v1/fits/{fit}/analysis", params={"samples": MAX_SAMPLES, "horizon": 5}, headers=alice
    )
    assert small.status_code == 200
