"""The `rlqr` client commands as a user runs them (`python -m cli ...` as processes) against a
running service with a worker (SQLite): what they print, their exit statuses, errors as one line
and never a traceback, where the key comes from; and `rlqr keys` without a database."""

import json
import subprocess
import sys

import numpy as np
import pytest
import scipy.io

from rlqr_client import Client
from tests.service.client_service import closed_port, double_integrator, running_service


@pytest.fixture(scope="module")
def running(tmp_path_factory):
    directory = tmp_path_factory.mktemp("cli")
    with running_service(directory) as running:
        yield running


@pytest.fixture(scope="module")
def client(running):
    with Client(running.url, running.key) as client:
        yield client


@pytest.fixture(scope="module")
def dataset(client):
    return client.create_dataset("double integrator", double_integrator())


def rlqr(
    *arguments: str, environment: dict[str, str], cwd=None, timeout: float = 120
) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "cli", *arguments],
        capture_output=True,
        text=True,
        env=environment,
        cwd=cwd,
        timeout=timeout,
    )


@pytest.fixture
def user(running, tmp_path):
    """`rlqr` run with the service's URL and key in the environment, in an empty directory."""

    def run(*arguments: str, timeout: float = 120, **environment: str) -> subprocess.CompletedProcess:
        variables = running.environment(RLQR_URL=running.url, RLQR_KEY=running.key, **environment)
        return rlqr(*arguments, environment=variables, cwd=tmp_path, timeout=timeout)

    return run


def one_error_line(shown: subprocess.CompletedProcess) -> str:
    """The only error line of stderr (beside progress bars and warnings), `rlqr: ...`."""
    assert "Traceback" not in shown.stderr, shown.stderr
    lines = [
        line
        for line in shown.stderr.splitlines()
        if line.startswith("rlqr: ") and not line.startswith("rlqr: warning: ")
    ]
    assert len(lines) == 1, shown.stderr
    return lines[0]


def spec_file(tmp_path, dataset, **more) -> str:
    path = tmp_path / "spec.json"
    spec = {"dataset_id": dataset["id"], "layer": "dare", "learn": ["A_bar", "B_bar"], "iterations": 3}
    path.write_text(json.dumps(spec | more))
    return str(path)


def test_a_fit_submitted_watched_listed_labelled_and_exported(user, client, dataset, tmp_path):
    shown = user("fit", "submit", spec_file(tmp_path, dataset), "--watch", "--name", "cli", "--tag", "cli")
    assert shown.returncode == 0, shown.stderr
    fit_id = shown.stdout.strip()
    assert client.get_fit(fit_id)["state"] == "succeeded"
    K = client.controller(fit_id)["K"]

    controller = client.controller(fit_id)
    robustness = controller["robustness"]
    recommended = next(
        (c["K"] for c in robustness["candidates"] if c["name"] == robustness["recommended"]), controller["K"]
    )
    for arguments, expected in (((), recommended), (("--candidate", "learned"), K)):
        gain = user("fit", "gain", fit_id, *arguments)  # the gain to deploy on stdout, for a script
        assert gain.returncode == 0 and "K (1 x 2, u = K x):" in gain.stderr
        rows = gain.stdout.splitlines()
        assert len(rows) == len(expected) and np.allclose(
            [[float(v) for v in row.split()] for row in rows], expected, rtol=1e-5
        )
    assert (
        f"printed: the {robustness['recommended']} gain (recommended)" in user("fit", "gain", fit_id).stderr
    )
    missing = user("fit", "gain", fit_id, "--candidate", "nonsense")
    assert missing.returncode == 1 and one_error_line(missing).startswith(
        "rlqr: the fit has no candidate 'nonsense'"
    )
    assert json.loads(user("fit", "gain", fit_id, "--json").stdout)["K"] == K

    listed = user("fit", "list", "--tag", "cli", "--state", "succeeded")
    assert listed.returncode == 0
    header, *lines = listed.stdout.splitlines()
    assert header.split()[:3] == ["id", "state", "progress"] and [line.split()[:3] for line in lines] == [
        [fit_id, "succeeded", "3/3"]
    ]
    as_json = json.loads(user("fit", "list", "--sort=-name", "--limit", "1", "--json").stdout)
    assert len(as_json) == 1

    tagged = user(
        "fit", "tag", fit_id, "--name", "renamed", "--tag", "kept", "--untag", "cli", "--notes", "n"
    )
    assert tagged.returncode == 0, tagged.stderr
    fit = client.get_fit(fit_id)
    assert (fit["name"], fit["tags"], fit["notes"]) == ("renamed", ["kept"], "n")
    assert user("fit", "tag", fit_id).returncode == 1  # nothing to change

    exported = user("fit", "export", fit_id, "-o", str(tmp_path / "controller.mat"))
    assert exported.returncode == 0, exported.stderr
    np.testing.assert_array_equal(scipy.io.loadmat(tmp_path / "controller.mat")["K"], K)
    exported = user("fit", "export", fit_id, "-o", str(tmp_path / "controller.bin"), "--format", "npz")
    np.testing.assert_array_equal(np.load(tmp_path / "controller.bin")["K"], K)

    assert "Conflict" in one_error_line(user("fit", "cancel", fit_id))


def test_a_batch_summary_as_a_table_and_as_csv(user, client, dataset):
    spec = {"dataset_id": dataset["id"], "layer": "dare", "iterations": 2}
    batch = client.create_batch(spec=spec, sweep={"seed": [0, 1]}, tags=["cli"])
    client.wait_batch(batch["id"], progress=False, timeout=120)
    summary = client.batch_summary(batch["id"])

    table = user("batch", "summary", batch["id"])
    assert table.returncode == 0, table.stderr
    header, *rows, best = table.stdout.splitlines()
    assert header.split()[:3] == ["fit", "state", "seed"] and len(rows) == 2
    starred = [row.split()[1] for row in rows if row.startswith("*")]
    assert starred == [summary["best_fit_id"]] and best.endswith(f"{summary['best_fit_id']} (*)")
    csv = user("batch", "summary", batch["id"], "--csv").stdout
    assert csv == client.batch_summary_csv(batch["id"])
    assert batch["id"] in user("batch", "list", "--tag", "cli").stdout


def test_a_failed_fit_exits_non_zero_with_its_error(user, dataset, tmp_path):
    infeasible = {"D": (0.01 * np.eye(3)).tolist()}
    shown = user(
        "fit",
        "submit",
        spec_file(tmp_path, dataset, layer="robust", learn=["A_bar", "B_bar", "D"], init=infeasible),
        "--watch",
    )
    assert shown.returncode == 3
    line = one_error_line(shown)
    assert line.startswith("rlqr: the fit failed: iteration 1") and "infeasible" in line


def test_errors_are_one_line(user, running):
    port = closed_port()
    shown = user("fit", "show", "fit_x", "--url", f"http://127.0.0.1:{port}")
    assert shown.returncode == 1
    assert shown.stderr == f"rlqr: cannot reach http://127.0.0.1:{port}: connection refused\n"

    shown = user("fit", "show", "fit_missing")
    assert shown.returncode == 1 and shown.stderr == "rlqr: 404 Not found: no fit fit_missing\n"

    shown = user("fit", "list", "--filter", "nonsense < 1")
    assert shown.returncode == 1 and one_error_line(shown).startswith("rlqr: 422 Invalid request: filter: ")

    shown = user("fit", "list", "--key", "not-a-key")
    assert shown.returncode == 1 and shown.stderr == "rlqr: 401 Unauthorized: the key is not valid\n"


def test_no_worker_warns_then_the_timeout_ends_the_wait(user, running, client, dataset, tmp_path):
    with running.without_worker():
        shown = user(
            "fit", "submit", spec_file(tmp_path, dataset), "--watch", "--timeout", "2", "--warn-after", "0.5"
        )
        fit_id = shown.stdout.strip()
        client.cancel_fit(fit_id)
    assert shown.returncode == 4, shown.stderr
    assert "rlqr: warning: the fit" in shown.stderr and "no worker seems to be taking fits" in shown.stderr
    assert one_error_line(shown) == f"rlqr: the fit {fit_id} is still queued after 2 s: no worker took it"


def test_the_key_from_the_config_directory_or_none(running, tmp_path):
    home, config = tmp_path / "home", tmp_path / "config"
    environment = running.environment(RLQR_URL=running.url, HOME=str(home), XDG_CONFIG_HOME=str(config))
    shown = rlqr("dataset", "list", environment=environment, cwd=tmp_path)
    assert shown.returncode == 1
    assert one_error_line(shown).startswith(
        "rlqr: no API key: pass one (--key), set RLQR_KEY or RLQR_KEY_FILE"
    )
    (config / "rlqr").mkdir(parents=True)
    (config / "rlqr" / "key").write_text(running.key + "\n")
    shown = rlqr("dataset", "list", environment=environment, cwd=tmp_path)
    assert shown.returncode == 0 and "double integrator" in shown.stdout, shown.stderr
    shown = rlqr("dataset", "list", environment=environment | {"RLQR_KEY": "wrong"}, cwd=tmp_path)
    assert shown.returncode == 1 and "401" in shown.stderr  # the environment comes before the file


def test_the_demo_runs_a_robust_fit_and_prints_both_gains(user):
    shown = user("demo", "--iterations", "2", timeout=240)
    assert shown.returncode == 0, shown.stderr
    learned = shown.stdout.split("learned K:\n")[1].split("expert's K*:\n")
    K = [[float(v) for v in line.split()] for line in learned[0].strip().splitlines()]
    expert = [[float(v) for v in line.split()] for line in learned[1].splitlines()[:3]]
    assert np.array(K).shape == np.array(expert).shape == (3, 3) and np.isfinite(K).all()
    assert "relative error |K - K*| / |K*| = " in shown.stdout


@pytest.mark.parametrize("listing", [("dataset", "list"), ("fit", "list")])
def test_a_listing_whose_reader_stops_reading_ends_quietly(running, listing):
    """`rlqr fit list | head -1`: the pipe closed before the listing is written."""
    variables = running.environment(RLQR_URL=running.url, RLQR_KEY=running.key)
    listed = subprocess.Popen(
        [sys.executable, "-m", "cli", *listing], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=variables
    )
    listed.stdout.close()  # before the command has even started: its first write meets a closed pipe
    _, errors = listed.communicate(timeout=120)
    assert listed.returncode == 0 and b"Traceback" not in errors and b"BrokenPipe" not in errors, errors


def test_an_invalid_setting_is_one_line_naming_its_variable(running, tmp_path):
    environment = running.environment(RLQR_GROUP_SIZE="300", RLQR_LEASE_SECONDS="5")
    shown = rlqr("worker", "--once", environment=environment, cwd=tmp_path)
    assert shown.returncode == 2, shown.stderr
    assert (
        one_error_line(shown)
        == "rlqr: invalid setting RLQR_GROUP_SIZE: Input should be less than or equal to 256 (got '300')"
    )
    shown = rlqr("worker", "--once", environment=environment | {"RLQR_GROUP_SIZE": "4"}, cwd=tmp_path)
    assert shown.returncode == 2 and one_error_line(shown).startswith(
        "rlqr: invalid settings: RLQR_WORKER_HEARTBEAT_SECONDS (10) must be less than RLQR_LEASE_SECONDS (5)"
    )


def test_the_demos_fit_ends_on_its_learned_gain_without_warnings():
    """A newcomer's first fit: the learned gain recommended, close to the expert's, nothing to warn of."""
    import torch

    from cli.commands import demo_fit
    from robustlqr.imitation import FitSpec, fit

    system, trajectories, spec = demo_fit(seed=0, iterations=40)
    outcome = fit(FitSpec(**spec), trajectories, ground_truth=system)
    assert outcome.robustness.recommended == "learned" and outcome.warnings == []
    assert float((outcome.K - system.K).norm() / system.K.norm()) < 0.05
    assert torch.isfinite(torch.tensor(outcome.worst_case_cost))


def test_keys_list_refuses_a_database_that_does_not_exist(tmp_path, running):
    missing = tmp_path / "nowhere.db"
    environment = running.environment()
    shown = rlqr(
        "--database-url", f"sqlite:///{missing}", "keys", "list", environment=environment, cwd=tmp_path
    )
    assert shown.returncode == 1 and not missing.exists()
    assert one_error_line(shown).startswith(f"rlqr: no database at {missing}")
    shown = rlqr("keys", "revoke", "abc", environment=environment, cwd=tmp_path)  # ./rlqr.db: none here
    assert shown.returncode == 1 and not (tmp_path / "rlqr.db").exists()
    assert one_error_line(shown).startswith(f"rlqr: no database at {tmp_path / 'rlqr.db'}")
    shown = rlqr("keys", "list", environment=environment | {"RLQR_DATABASE_URL": running.database_url})
    assert shown.returncode == 0 and shown.stdout.startswith("default\t")
