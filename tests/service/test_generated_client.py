"""A client generated from the app's OpenAPI document (openapi-python-client, with the project's
openapi-python-client.yaml) runs the tour against a real `rlqr serve --with-worker`: a dataset,
a fit, its controller, read through the generated models, fields named D included."""

import importlib
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from app.core.config import Settings
from app.main import create_app
from tests.service.processes import start_serve, wait_for

pytestmark = pytest.mark.processes  # the generator, and the service it runs the tour against

pytest.importorskip(
    "openapi_python_client", reason="openapi-python-client is not installed (it comes with the dev extras)"
)

ROOT = Path(__file__).parents[2]
CONFIG = ROOT / "openapi-python-client.yaml"
PACKAGE = "rlqr_generated"


def generate(directory: Path) -> str:
    """The generated package in `directory` (its output, for the test's messages)."""
    document = directory / "openapi.json"
    document.write_text(json.dumps(create_app(Settings(database_url="sqlite://")).openapi()))
    # Its hooks (python3, ruff) are looked up on PATH: the ones beside this interpreter.
    environment = os.environ | {"PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    command = [sys.executable, "-m", "openapi_python_client", "generate", "--path", str(document)]
    command += ["--output-path", str(directory / PACKAGE), "--meta", "none", "--config", str(CONFIG)]
    run = subprocess.run(command, env=environment, capture_output=True, text=True, timeout=300)
    output = run.stdout + run.stderr
    assert run.returncode == 0, output
    return output


class Operations:
    """The generated modules of the fits operations, by name."""

    def __init__(self, *names: str):
        for name in names:
            setattr(self, name, importlib.import_module(f"{PACKAGE}.api.fits.{name}"))


@pytest.fixture
def generated(tmp_path):
    output = generate(tmp_path)
    sys.path.insert(0, str(tmp_path))
    try:
        yield importlib.import_module(PACKAGE), output
    finally:
        sys.path.remove(str(tmp_path))
        for name in [name for name in sys.modules if name == PACKAGE or name.startswith(f"{PACKAGE}.")]:
            del sys.modules[name]


def test_the_generator_reads_the_whole_document_without_a_warning(generated):
    _, output = generated
    assert "Warning" not in output and "WARNING" not in output, output
    assert "Skipping Integration" not in output, output  # the D hook and ruff both ran


def test_the_tour_through_a_generated_client(generated, tmp_path, expert_payload):
    client_package, _ = generated
    models = importlib.import_module(f"{PACKAGE}.models")
    create_dataset = importlib.import_module(f"{PACKAGE}.api.datasets.create_dataset")
    fits = Operations("create_fit", "get_fit", "get_controller", "fit_events", "fit_plot")

    serve_dir = tmp_path / "serve"
    serve_dir.mkdir()
    with open(serve_dir / "serve.log", "w") as log:
        served = start_serve(serve_dir, "--with-worker", log=log)
    try:
        key = served.headers["Authorization"].removeprefix("Bearer ")
        client = client_package.AuthenticatedClient(
            base_url=str(served.client.base_url), token=key, timeout=60
        )
        truth = expert_payload["ground_truth"]

        dataset = create_dataset.sync(
            client=client,
            body=models.DatasetCreate.from_dict(
                {"name": "generated", "trajectories": expert_payload["trajectories"], "ground_truth": truth}
            ),
        )
        assert isinstance(dataset, models.DatasetOut), dataset
        assert (dataset.n, dataset.m, dataset.has_ground_truth) == (2, 1, True)

        known = models.ParameterValues(
            a_bar=truth["A_bar"], b_bar=truth["B_bar"], sigma=truth["sigma"], q=truth["Q"], r=truth["R"]
        )
        created = fits.create_fit.sync_detailed(
            client=client,
            body=models.FitCreate(
                dataset_id=dataset.id,
                layer=models.Layer.ROBUST,
                learn=[models.ParameterName.D],
                known=known,
                iterations=3,
                name="through the generated client",
            ),
        )
        assert created.status_code == 202, created.content
        assert created.headers["location"] == f"/v1/fits/{created.parsed.id}"
        assert created.headers["x-request-id"]
        fit_id = created.parsed.id

        def finished():
            fit = fits.get_fit.sync(fit_id, client=client)
            return fit if fit.state not in (models.FitState.QUEUED, models.FitState.RUNNING) else None

        fit = wait_for(finished, 180, "the fit to finish")
        assert fit.state == models.FitState.SUCCEEDED, (
            fit.error,
            (serve_dir / "serve.log").read_text()[-3000:],
        )
        assert fit.layer == models.Layer.ROBUST and fit.name == "through the generated client"
        # The spec as run, typed: its known values by name, every default filled in.
        assert isinstance(fit.spec, models.FitSpec)
        assert fit.spec.known.sigma == truth["sigma"] and fit.spec.known.a_bar == truth["A_bar"]
        assert (
            fit.spec.learn == [models.ParameterName.D]
            and fit.spec.optimizer.name == models.OptimizerName.ADAM
        )

        controller = fits.get_controller.sync(fit_id, client=client)
        assert isinstance(controller, models.ControllerOut), controller
        raw = served.client.get(f"/v1/fits/{fit_id}/controller", headers=served.headers).json()
        # What the generated model read is what the API sent, D (as `d`) the robust layer's set.
        for attribute, field, shape in (
            ("k", "K", (1, 2)),
            ("a_bar", "A_bar", (2, 2)),
            ("b_bar", "B_bar", (2, 1)),
        ):
            value = getattr(controller, attribute)
            assert value == raw[field] and (len(value), len(value[0])) == shape
        assert (
            controller.d == raw["D"] and len(controller.d) == 3 and all(len(row) == 3 for row in controller.d)
        )
        assert all(math.isfinite(x) for row in controller.d for x in row)
        assert all(abs(controller.d[i][j] - controller.d[j][i]) < 1e-9 for i in range(3) for j in range(3))
        assert controller.d[0][0] > 0 and controller.sigma == raw["sigma"] > 0
        assert controller.q == truth["Q"] and controller.r == truth["R"]
        assert controller.spectral_radius == raw["spectral_radius"] < 1
        assert controller.to_dict()["D"] == raw["D"]  # and back under the API's name

        events = fits.fit_events.sync(fit_id, client=client)
        assert "event: end" in events and '"state": "succeeded"' in events

        plot = fits.fit_plot.sync(fit_id, client=client)
        assert plot.payload.read().startswith(b"\x89PNG\r\n\x1a\n")

        missing = fits.get_fit.sync_detailed("fit_" + "0" * 32, client=client)
        assert missing.status_code == 404
        assert isinstance(missing.parsed, models.ProblemDetail) and missing.parsed.status == 404
    finally:
        served.client.close()
        served.process.terminate()
        served.process.wait(timeout=90)
