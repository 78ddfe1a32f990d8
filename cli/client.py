"""The `rlqr` client commands: talk to a running service over HTTP."""

import json
import sys
import time
from pathlib import Path
from typing import TextIO

import httpx
import torch

from app.models import TERMINAL_STATES, FitState
from robustlqr.imitation import demonstrations, synthetic_expert


def connect(url: str, key: str | None, key_file: Path) -> httpx.Client:
    key = key or key_file.read_text().strip()
    return httpx.Client(base_url=url, headers={"Authorization": f"Bearer {key}"}, timeout=60)


def checked(response: httpx.Response) -> dict:
    if response.is_error:
        sys.exit(f"{response.status_code}: {response.json().get('detail', response.text)}")
    return response.json()


def watch(client: httpx.Client, fit_id: str, out: TextIO = sys.stderr) -> dict:
    """Poll a fit to its end, drawing a progress bar."""
    while True:
        fit = checked(client.get(f"/v1/fits/{fit_id}"))
        done, total = fit["progress"]["iteration"], max(fit["progress"]["total"], 1)
        bar = "#" * int(30 * done / total)
        out.write(f"\r{fit['state']:>9} [{bar:<30}] {done}/{total}")
        out.flush()
        if fit["state"] in TERMINAL_STATES:
            out.write("\n")
            return fit
        time.sleep(0.5)


def watch_to_end(client: httpx.Client, fit_id: str, out: TextIO = sys.stderr) -> dict:
    """`watch`, then say how it ended: a failed or cancelled fit exits non-zero with its error;
    a succeeded one's warnings are printed."""
    fit = watch(client, fit_id, out)
    if fit["state"] != FitState.SUCCEEDED:
        sys.exit(f"the fit {fit['state']}" + (f": {fit['error']}" if fit["error"] else ""))
    for warning in gain(client, fit_id)["warnings"]:
        out.write(f"warning: {warning}\n")
    return fit


def submit(client: httpx.Client, spec_file: Path) -> dict:
    return checked(client.post("/v1/fits", json=json.loads(spec_file.read_text())))


def gain(client: httpx.Client, fit_id: str) -> dict:
    return checked(client.get(f"/v1/fits/{fit_id}/controller"))


def demo(client: httpx.Client, seed: int, iterations: int) -> None:
    """A synthetic robust expert, its demonstrations posted, a robust fit of D, K beside K*."""
    system = synthetic_expert(3, 3, seed=seed)
    trajectories = demonstrations(system, 64, 20, torch.Generator().manual_seed(seed))
    body = {
        "name": f"demo expert (seed {seed})",
        "trajectories": [{"states": t.states.tolist(), "actions": t.actions.tolist()} for t in trajectories],
        "ground_truth": system.as_dict(),
    }
    dataset = checked(client.post("/v1/datasets", json=body))
    print(f"dataset {dataset['id']}: {dataset['trajectory_count']} demonstrations of the expert")
    known = {k: v for k, v in system.as_dict().items() if k in ("A_bar", "B_bar", "sigma", "Q", "R")}
    # The paper's S1 setting: the model known, a diagonal D learned from 50 I.
    spec = {
        "dataset_id": dataset["id"],
        "layer": "robust",
        "learn": ["D"],
        "known": known,
        "init": {"D": (50.0 * torch.eye(system.D.shape[0], dtype=torch.float64)).tolist()},
        "D_structure": "diagonal",
        "loss": "action",
        "iterations": iterations,
        "optimizer": {"name": "rmsprop", "lr": 0.05},
    }
    fit = checked(client.post("/v1/fits", json=spec))
    print(f"fit {fit['id']} queued")
    fit = watch(client, fit["id"])
    if fit["state"] != FitState.SUCCEEDED:
        sys.exit(f"the fit {fit['state']}: {fit['error']}")
    controller = gain(client, fit["id"])
    K, expert = torch.tensor(controller["K"], dtype=torch.float64), system.K
    assert expert is not None  # synthetic_expert gives the expert's gain
    print("learned K:\n", K.numpy().round(4), "\nexpert's K*:\n", expert.numpy().round(4))
    print(f"relative error |K - K*| / |K*| = {float((K - expert).norm() / expert.norm()):.4f}")
    print(f"certified worst-case cost {controller['worst_case_cost']:.4f}")
    print(f"validation cost {controller['validation_cost']:.3f}")
