"""The catalogue of bad input: each named request gets its 4xx problem+json naming the field at
fault, and the database holds afterwards exactly what it held before."""

import gzip
import io
import json

import numpy as np
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from app.core.config import Settings
from app.core.security import create_key
from app.db import Database
from app.main import create_app
from app.migrate import upgrade
from app.models import (
    ApiKey,
    Batch,
    BatchTag,
    Dataset,
    DatasetTrajectory,
    Evaluation,
    Fit,
    FitTag,
    IdempotencyRecord,
    Tenant,
)

LIMITS = {
    "max_trajectories": 3,
    "max_trajectory_length": 4,
    "max_state_dim": 3,
    "max_action_dim": 2,
    "max_batch_fits": 4,
    "max_body_bytes": 64 * 1024,
    "max_dataset_values": 60,
}
I2 = [[1.0, 0.0], [0.0, 1.0]]


def trajectory(n=2, m=1, steps=2, value=0.1):
    return {"states": [[value] * n for _ in range(steps + 1)], "actions": [[0.0] * m for _ in range(steps)]}


def dataset(**changes):
    return {"name": "x", "trajectories": [trajectory()]} | changes


def ellipsoid(**changes):
    centre = {"A_bar": I2, "B_bar": [[0.0], [1.0]], "D": [[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]]}
    return {"kind": "ellipsoid"} | centre | changes


def fit(**changes):
    return {"dataset_id": "$DATASET", "layer": "dare", "learn": ["A_bar", "B_bar"]} | changes


KNOWN_MODEL = {"A_bar": I2, "B_bar": [[1.0], [0.0]], "sigma": 0.1}


def robust_fit(**changes):
    return fit(layer="robust", learn=["D"], known=KNOWN_MODEL) | changes


def npz(**arrays) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


CSV_OK_HEADER = "trajectory,step,x1,x2,u1\n"

# (name, method, path, request, expected status, field named in `errors`)
CATALOGUE = [
    # Datasets: shapes
    (
        "too many trajectories",
        "POST",
        "/v1/datasets",
        {"json": dataset(trajectories=[trajectory()] * 4)},
        422,
        "trajectories",
    ),
    ("no trajectories", "POST", "/v1/datasets", {"json": dataset(trajectories=[])}, 422, "trajectories"),
    (
        "empty trajectory",
        "POST",
        "/v1/datasets",
        {"json": dataset(trajectories=[{"states": [[0.1, 0.2]], "actions": []}])},
        422,
        "trajectories[0].actions",
    ),
    (
        "trajectory beyond the length limit",
        "POST",
        "/v1/datasets",
        {"json": dataset(trajectories=[trajectory(steps=5)])},
        422,
        "trajectories[0].actions",
    ),
    (
        "n beyond the limit",
        "POST",
        "/v1/datasets",
        {"json": dataset(trajectories=[trajectory(n=4)])},
        422,
        "trajectories[0].states",
    ),
    (
        "m beyond the limit",
        "POST",
        "/v1/datasets",
        {"json": dataset(trajectories=[trajectory(m=3)])},
        422,
        "trajectories[0].actions",
    ),
    (
        "n of 0",
        "POST",
        "/v1/datasets",
        {"json": dataset(trajectories=[trajectory(n=0)])},
        422,
        "trajectories[0].states[0]",
    ),
    (
        "m of 0",
        "POST",
        "/v1/datasets",
        {"json": dataset(trajectories=[trajectory(m=0)])},
        422,
        "trajectories[0].actions[0]",
    ),
    (
        "ragged states",
        "POST",
        "/v1/datasets",
        {
            "json": dataset(
                trajectories=[{"states": [[0.1, 0.2], [0.1], [0.3, 0.4]], "actions": [[0.0], [0.0]]}]
            )
        },
        422,
        "trajectories[0].states",
    ),
    (
        "ragged actions",
        "POST",
        "/v1/datasets",
        {"json": dataset(trajectories=[{"states": [[0.1, 0.2]] * 3, "actions": [[0.0], [0.0, 1.0]]}])},
        422,
        "trajectories[0].actions",
    ),
    (
        "one state too few",
        "POST",
        "/v1/datasets",
        {"json": dataset(trajectories=[{"states": [[0.1, 0.2]] * 2, "actions": [[0.0], [0.0]]}])},
        422,
        "trajectories[0].states",
    ),
    (
        "trajectories of different n",
        "POST",
        "/v1/datasets",
        {"json": dataset(trajectories=[trajectory(), trajectory(n=3)])},
        422,
        "trajectories[1].states",
    ),
    (
        "a matrix that is a number",
        "POST",
        "/v1/datasets",
        {"json": dataset(trajectories=[{"states": 1.0, "actions": [[0.0]]}])},
        422,
        "trajectories[0].states",
    ),
    # Datasets: numbers
    (
        "NaN as a JSON number",
        "POST",
        "/v1/datasets",
        {"json": dataset(trajectories=[trajectory(value=float("nan"))])},
        422,
        "trajectories[0].states[0][0]",
    ),
    (
        "Infinity as a JSON number",
        "POST",
        "/v1/datasets",
        {"json": dataset(trajectories=[trajectory(value=float("inf"))])},
        422,
        "trajectories[0].states[0][0]",
    ),
    (
        "-Infinity as a JSON number",
        "POST",
        "/v1/datasets",
        {"json": dataset(trajectories=[trajectory(value=float("-inf"))])},
        422,
        "trajectories[0].states[0][0]",
    ),
    (
        "NaN as a string",
        "POST",
        "/v1/datasets",
        {"json": dataset(trajectories=[trajectory(value="NaN")])},
        422,
        "trajectories[0].states[0][0]",
    ),
    (
        "infinity as a string",
        "POST",
        "/v1/datasets",
        {"json": dataset(trajectories=[trajectory(value="inf")])},
        422,
        "trajectories[0].states[0][0]",
    ),
    (
        "a word for a number",
        "POST",
        "/v1/datasets",
        {"json": dataset(trajectories=[trajectory(value="one")])},
        422,
        "trajectories[0].states[0][0]",
    ),
    (
        "a number beyond float64",
        "POST",
        "/v1/datasets",
        {
            "content": b'{"name": "x", "trajectories": [{"states": '
            b'[[1e400, 0.1], [0.1, 0.1]], "actions": [[0.0]]}]}',
            "headers": {"Content-Type": "application/json"},
        },
        422,
        "trajectories[0].states[0][0]",
    ),
    # Datasets: other fields
    ("empty name", "POST", "/v1/datasets", {"json": dataset(name="")}, 422, "name"),
    ("name too long", "POST", "/v1/datasets", {"json": dataset(name="x" * 201)}, 422, "name"),
    ("unknown field", "POST", "/v1/datasets", {"json": dataset(colour="blue")}, 422, "colour"),
    (
        "unknown field in a trajectory",
        "POST",
        "/v1/datasets",
        {"json": dataset(trajectories=[trajectory() | {"rewards": [1.0, 1.0]}])},
        422,
        "trajectories[0].rewards",
    ),
    (
        "ground truth A_bar of the wrong shape",
        "POST",
        "/v1/datasets",
        {
            "json": dataset(
                ground_truth={
                    "A_bar": [[1.0]],
                    "B_bar": [[1.0], [0.0]],
                    "D": np.eye(3).tolist(),
                    "sigma": 0.1,
                }
            )
        },
        422,
        "ground_truth.A_bar",
    ),
    (
        "ground truth D not positive definite",
        "POST",
        "/v1/datasets",
        {
            "json": dataset(
                ground_truth={"A_bar": I2, "B_bar": [[1.0], [0.0]], "D": (-np.eye(3)).tolist(), "sigma": 0.1}
            )
        },
        422,
        "ground_truth.D",
    ),
    (
        "ground truth sigma of 0",
        "POST",
        "/v1/datasets",
        {
            "json": dataset(
                ground_truth={"A_bar": I2, "B_bar": [[1.0], [0.0]], "D": np.eye(3).tolist(), "sigma": 0.0}
            )
        },
        422,
        "ground_truth.sigma",
    ),
    # Bodies that are not JSON objects
    (
        "truncated JSON",
        "POST",
        "/v1/datasets",
        {"content": b'{"name": "x", "trajectories": [', "headers": {"Content-Type": "application/json"}},
        422,
        "body",
    ),
    ("a JSON array for an object", "POST", "/v1/datasets", {"json": [dataset()]}, 422, "body"),
    (
        "invalid UTF-8",
        "POST",
        "/v1/datasets",
        {"content": b'{"name": "\xff"}', "headers": {"Content-Type": "application/json"}},
        400,
        "body",
    ),
    (
        "wrong content type",
        "POST",
        "/v1/datasets",
        {"content": json.dumps(dataset()).encode(), "headers": {"Content-Type": "text/plain"}},
        415,
        "Content-Type",
    ),
    ("form data for JSON", "POST", "/v1/fits", {"data": {"layer": "dare"}}, 415, "Content-Type"),
    (
        "a body beyond the size limit",
        "POST",
        "/v1/datasets",
        {"json": dataset(name="x" * (LIMITS["max_body_bytes"] + 1))},
        413,
        "body",
    ),
    (
        "a JSON dataset of more numbers than a dataset holds",
        "POST",
        "/v1/datasets",
        {"json": dataset(trajectories=[trajectory(n=3, m=2, steps=4)] * 3)},
        422,
        "trajectories",
    ),
    # Uploads
    (
        "an .npz that is not a zip",
        "POST",
        "/v1/datasets/upload",
        {"data": {"name": "u"}, "files": {"file": ("d.npz", b"not a zip at all")}},
        422,
        "file",
    ),
    (
        "an .npz without states",
        "POST",
        "/v1/datasets/upload",
        {"data": {"name": "u"}, "files": {"file": ("d.npz", npz(actions=np.zeros((1, 2, 1))))}},
        422,
        "file",
    ),
    (
        "an .npz of the wrong rank",
        "POST",
        "/v1/datasets/upload",
        {"data": {"name": "u"}, "files": {"file": ("d.npz", npz(states=np.zeros(3), actions=np.zeros(2)))}},
        422,
        "file",
    ),
    (
        "a CSV without the header",
        "POST",
        "/v1/datasets/upload",
        {"data": {"name": "u"}, "files": {"file": ("d.csv", b"1,2,3\n4,5,6\n")}},
        422,
        "file",
    ),
    (
        "a CSV with a short row",
        "POST",
        "/v1/datasets/upload",
        {
            "data": {"name": "u"},
            "files": {"file": ("d.csv", (CSV_OK_HEADER + "0,0,0.1,0.2,0.0\n0,1,0.1\n").encode())},
        },
        422,
        "file",
    ),
    (
        "a CSV with a word for a number",
        "POST",
        "/v1/datasets/upload",
        {
            "data": {"name": "u"},
            "files": {"file": ("d.csv", (CSV_OK_HEADER + "0,0,0.1,zero,0.0\n0,1,0.1,0.2,\n").encode())},
        },
        422,
        "file",
    ),
    (
        "a file neither npz nor CSV",
        "POST",
        "/v1/datasets/upload",
        {"data": {"name": "u"}, "files": {"file": ("d.txt", b"hello")}},
        422,
        "file",
    ),
    ("an upload without a file", "POST", "/v1/datasets/upload", {"data": {"name": "u"}}, 422, "file"),
    (
        "an upload with two files",
        "POST",
        "/v1/datasets/upload",
        {
            "data": {"name": "u"},
            "files": [
                ("file", ("d.npz", npz(states=np.zeros((1, 3, 2)), actions=np.zeros((1, 2, 1))))),
                ("file", ("e.csv", b"x")),
            ],
        },
        422,
        "file",
    ),
    (
        "an upload with a field the form does not have",
        "POST",
        "/v1/datasets/upload",
        {
            "data": {"name": "u", "nmae": "v"},
            "files": {"file": ("d.npz", npz(states=np.zeros((1, 3, 2)), actions=np.zeros((1, 2, 1))))},
        },
        422,
        "nmae",
    ),
    (
        "an upload naming its dataset twice",
        "POST",
        "/v1/datasets/upload",
        {
            "data": {"name": ["u", "v"]},
            "files": {"file": ("d.npz", npz(states=np.zeros((1, 3, 2)), actions=np.zeros((1, 2, 1))))},
        },
        422,
        "name",
    ),
    (
        "a file part without a filename",
        "POST",
        "/v1/datasets/upload",
        {
            "data": {"name": "u"},
            "files": {"file": ("", npz(states=np.zeros((1, 3, 2)), actions=np.zeros((1, 2, 1))))},
        },
        422,
        "file",
    ),
    (
        "an .npz of complex numbers",
        "POST",
        "/v1/datasets/upload",
        {
            "data": {"name": "u"},
            "files": {"file": ("d.npz", npz(states=np.zeros((1, 3, 2)) + 1j, actions=np.zeros((1, 2, 1))))},
        },
        422,
        "file",
    ),
    (
        "an .npz of more numbers than a dataset holds, each axis within its limit",
        "POST",
        "/v1/datasets/upload",
        {
            "data": {"name": "u"},
            "files": {"file": ("d.npz", npz(states=np.zeros((3, 5, 3)), actions=np.zeros((3, 4, 2))))},
        },
        422,
        "file",
    ),
    (
        "a CSV with its steps out of order",
        "POST",
        "/v1/datasets/upload",
        {
            "data": {"name": "u"},
            "files": {"file": ("d.csv", (CSV_OK_HEADER + "0,1,0.1,0.2,0.0\n0,0,0.1,0.2,\n").encode())},
        },
        422,
        "file",
    ),
    (
        "a gzip-encoded body",
        "POST",
        "/v1/datasets",
        {
            "content": gzip.compress(json.dumps(dataset()).encode()),
            "headers": {"Content-Encoding": "gzip", "Content-Type": "application/json"},
        },
        415,
        "Content-Encoding",
    ),
    (
        "a body that claims an encoding it does not have",
        "POST",
        "/v1/datasets",
        {"json": dataset(), "headers": {"Content-Encoding": "br"}},
        415,
        "Content-Encoding",
    ),
    (
        "a transfer coding other than chunked",
        "POST",
        "/v1/datasets",
        {"json": dataset(), "headers": {"Transfer-Encoding": "gzip, chunked"}},
        501,
        "Transfer-Encoding",
    ),
    # Fit specs
    ("a parameter learned twice", "POST", "/v1/fits", {"json": fit(learn=["A_bar", "A_bar"])}, 422, "learn"),
    (
        "a parameter both known and learned",
        "POST",
        "/v1/fits",
        {"json": fit(known={"A_bar": I2})},
        422,
        "known",
    ),
    (
        "an initial value for a known parameter",
        "POST",
        "/v1/fits",
        {"json": fit(init={"Q": I2})},
        422,
        "init",
    ),
    (
        "Q not symmetric",
        "POST",
        "/v1/fits",
        {"json": fit(known={"Q": [[1.0, 2.0], [0.0, 1.0]]})},
        422,
        "known.Q",
    ),
    (
        "Q symmetric, not positive definite",
        "POST",
        "/v1/fits",
        {"json": fit(known={"Q": [[1.0, 2.0], [2.0, 1.0]]})},
        422,
        "known.Q",
    ),
    ("R not positive definite", "POST", "/v1/fits", {"json": fit(known={"R": [[-1.0]]})}, 422, "known.R"),
    ("D of the wrong shape", "POST", "/v1/fits", {"json": robust_fit(init={"D": [[1.0]]})}, 422, "init.D"),
    (
        "D not symmetric",
        "POST",
        "/v1/fits",
        {"json": robust_fit(init={"D": [[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]})},
        422,
        "init.D",
    ),
    (
        "sigma negative",
        "POST",
        "/v1/fits",
        {"json": robust_fit(known=KNOWN_MODEL | {"sigma": -1.0})},
        422,
        "known.sigma",
    ),
    (
        "sigma of 0",
        "POST",
        "/v1/fits",
        {"json": robust_fit(known=KNOWN_MODEL | {"sigma": 0.0})},
        422,
        "known.sigma",
    ),
    (
        "NaN in a known matrix",
        "POST",
        "/v1/fits",
        {"json": fit(known={"Q": [[float("nan"), 0.0], [0.0, 1.0]]})},
        422,
        "known",
    ),
    ("a confidence of 1", "POST", "/v1/fits", {"json": fit(confidence=1.0)}, 422, "confidence"),
    ("learning only what the gain ignores", "POST", "/v1/fits", {"json": fit(learn=["sigma"])}, 422, "learn"),
    ("unknown layer", "POST", "/v1/fits", {"json": fit(layer="ilqr")}, 422, "layer"),
    ("unknown loss", "POST", "/v1/fits", {"json": fit(loss="huber")}, 422, "loss"),
    ("unknown parameter", "POST", "/v1/fits", {"json": fit(learn=["C"])}, 422, "learn[0]"),
    (
        "unknown optimizer",
        "POST",
        "/v1/fits",
        {"json": fit(optimizer={"name": "lbfgs"})},
        422,
        "optimizer.name",
    ),
    ("learning rate of 0", "POST", "/v1/fits", {"json": fit(optimizer={"lr": 0.0})}, 422, "optimizer.lr"),
    ("iterations beyond the limit", "POST", "/v1/fits", {"json": fit(iterations=10**6)}, 422, "iterations"),
    ("negative iterations", "POST", "/v1/fits", {"json": fit(iterations=-1)}, 422, "iterations"),
    ("minibatch of 0", "POST", "/v1/fits", {"json": fit(batch_size=0)}, 422, "batch_size"),
    (
        "validation fraction of 1",
        "POST",
        "/v1/fits",
        {"json": fit(validation_fraction=1.0)},
        422,
        "validation_fraction",
    ),
    ("horizon of 0", "POST", "/v1/fits", {"json": fit(horizon=0)}, 422, "horizon"),
    ("priority beyond the range", "POST", "/v1/fits", {"json": fit(priority=1000)}, 422, "priority"),
    ("unknown field in a spec", "POST", "/v1/fits", {"json": fit(epochs=3)}, 422, "epochs"),
    # The evaluation set and the data checks
    (
        "an evaluation set of an unknown kind",
        "POST",
        "/v1/fits",
        {"json": fit(robustness={"set": {"kind": "polytope"}})},
        422,
        "robustness.set",
    ),
    (
        "a relative set of a negative width",
        "POST",
        "/v1/fits",
        {"json": fit(robustness={"set": {"kind": "relative", "A": -0.1, "B": 0.1}})},
        422,
        "robustness.set.relative.A",
    ),
    (
        "a relative set without its widths",
        "POST",
        "/v1/fits",
        {"json": fit(robustness={"set": {"kind": "relative"}})},
        422,
        "robustness.set.relative.A",
    ),
    (
        "an ellipsoid with NaN",
        "POST",
        "/v1/fits",
        {"json": fit(robustness={"set": ellipsoid(D=[[float("nan"), 0, 0], [0, 1, 0], [0, 0, 1]])})},
        422,
        "robustness.set.ellipsoid.D",
    ),
    (
        "an ellipsoid of the wrong shape",
        "POST",
        "/v1/fits",
        {"json": fit(robustness={"set": ellipsoid(D=I2)})},
        422,
        "robustness.set.D",
    ),
    (
        "an ellipsoid not positive definite",
        "POST",
        "/v1/fits",
        {"json": fit(robustness={"set": ellipsoid(D=[[1, 0, 0], [0, -1, 0], [0, 0, 1]])})},
        422,
        "robustness.set.D",
    ),
    (
        "an ellipsoid that overflows in the fit's units",
        "POST",
        "/v1/fits",
        {"json": fit(robustness={"set": ellipsoid(D=[[1e308, 0, 0], [0, 1e308, 0], [0, 0, 1e308]])})},
        422,
        "robustness.set.D",
    ),
    (
        "an ellipsoid whose D's eigenvalues span more than float64 holds",
        "POST",
        "/v1/fits",
        {"json": fit(robustness={"set": ellipsoid(D=[[1e90, 0, 0], [0, 1e-200, 0], [0, 0, 1]])})},
        422,
        "robustness.set.D",
    ),
    (
        "an ellipsoid's centre that overflows",
        "POST",
        "/v1/fits",
        {"json": fit(robustness={"set": ellipsoid(A_bar=[[1e308, 0], [0, 1e308]])})},
        422,
        "robustness.set.A_bar",
    ),
    (
        "a known model that overflows",
        "POST",
        "/v1/fits",
        {"json": fit(learn=["B_bar"], known={"A_bar": [[1e200, 0], [0, 1]]})},
        422,
        "known.A_bar",
    ),
    (
        "a ragged known matrix",
        "POST",
        "/v1/fits",
        {"json": fit(learn=["B_bar"], known={"A_bar": [[1.0, 0.0], [1.0]]})},
        422,
        "known.A_bar",
    ),
    (
        "a finite-horizon fit that would plan for hours",
        "POST",
        "/v1/fits",
        {"json": fit(layer="finite_horizon", horizon=10_000, iterations=100)},
        422,
        "horizon",
    ),
    (
        "no draws from the set",
        "POST",
        "/v1/fits",
        {"json": fit(robustness={"samples": 0})},
        422,
        "robustness.samples",
    ),
    (
        "an unknown objective",
        "POST",
        "/v1/fits",
        {"json": fit(robustness={"objective": "win"})},
        422,
        "robustness.objective",
    ),
    (
        "a delay with the trajectory loss",
        "POST",
        "/v1/fits",
        {"json": fit(loss="trajectory", action_delay=1)},
        422,
        "action_delay",
    ),
    ("a delay as long as the data", "POST", "/v1/fits", {"json": fit(action_delay=2)}, 422, "action_delay"),
    ("a negative delay", "POST", "/v1/fits", {"json": fit(action_delay=-1)}, 422, "action_delay"),
    (
        "a dataset that does not exist",
        "POST",
        "/v1/fits",
        {"json": fit(dataset_id="ds_missing")},
        404,
        "dataset_id",
    ),
    (
        "a dataset of another tenant",
        "POST",
        "/v1/fits",
        {"json": fit(dataset_id="$BOBS_DATASET")},
        404,
        "dataset_id",
    ),
    (
        "both a dataset and trajectories",
        "POST",
        "/v1/fits",
        {"json": fit(trajectories=[trajectory()])},
        422,
        "dataset_id",
    ),
    (
        "neither a dataset nor trajectories",
        "POST",
        "/v1/fits",
        {"json": fit(dataset_id=None)},
        422,
        "dataset_id",
    ),
    (
        "inline trajectories, an empty list",
        "POST",
        "/v1/fits",
        {"json": fit(dataset_id=None, trajectories=[])},
        422,
        "trajectories",
    ),
    # Batches
    (
        "a sweep over an unknown field",
        "POST",
        "/v1/batches",
        {"json": {"spec": fit(), "sweep": {"colour": [1, 2]}}},
        422,
        "sweep.colour",
    ),
    ("both fits and a spec", "POST", "/v1/batches", {"json": {"spec": fit(), "fits": [fit()]}}, 422, "fits"),
    ("a batch of no fits", "POST", "/v1/batches", {"json": {"fits": []}}, 422, "fits"),
    (
        "a sweep beyond the batch limit",
        "POST",
        "/v1/batches",
        {"json": {"spec": fit(), "sweep": {"seed": [1, 2, 3], "iterations": [1, 2]}}},
        422,
        "sweep",
    ),
    (
        "a bad fit inside a batch",
        "POST",
        "/v1/batches",
        {"json": {"fits": [fit(), fit(layer="robust", learn=["D"], known={"A_bar": [[0.5]]})]}},
        422,
        "fits[1].known.A_bar",
    ),
    # Evaluations
    (
        "K of the wrong shape",
        "POST",
        "/v1/evaluations",
        {"json": {"K": [[1.0, 0.0, 0.0]], "A": I2, "B": [[1.0], [0.0]]}},
        422,
        "K",
    ),
    (
        "K ragged",
        "POST",
        "/v1/evaluations",
        {"json": {"K": [[0.0], [0.0, 0.0]], "A": [[0.0]], "B": [[0.0]]}},
        422,
        "K",
    ),
    ("an unknown query parameter", "GET", "/v1/fits?colour=blue", {}, 422, "colour"),
    ("a query parameter without a name", "GET", "/v1/datasets?=0", {}, 422, ""),
    ("a NUL in a query value", "GET", "/v1/fits?batch_id=%00", {}, 422, "batch_id"),
    ("a filter by an id of the wrong form", "GET", "/v1/fits?dataset_id=0.0", {}, 422, "dataset_id"),
    ("a filter by an unknown layer", "GET", "/v1/fits?layer=ilqr", {}, 422, "layer"),
    ("a NUL in a path", "GET", "/v1/fits/fit%00", {}, 422, "fit_id"),
    ("a NUL in a name", "POST", "/v1/datasets", {"json": dataset(name="a\u0000b")}, 422, "name"),
    ("a query parameter given twice", "GET", "/v1/fits?state=queued&state=failed", {}, 422, "state"),
    ("A without B", "POST", "/v1/evaluations", {"json": {"K": [[1.0, 0.0]], "A": I2}}, 422, "B"),
    (
        "an evaluation with both a model and a nominal model",
        "POST",
        "/v1/evaluations",
        {"json": {"K": [[1.0, 0.0]], "A": I2, "B": [[0.0], [1.0]], "A_bar": I2, "B_bar": [[0.0], [1.0]]}},
        422,
        "A",
    ),
    (
        "an evaluation with D beside a single model",
        "POST",
        "/v1/evaluations",
        {
            "json": {
                "K": [[1.0, 0.0]],
                "A": I2,
                "B": [[0.0], [1.0]],
                "D": [[50.0, 0, 0], [0, 50.0, 0], [0, 0, 50.0]],
            }
        },
        422,
        "D",
    ),
    (
        "an evaluation without a gain",
        "POST",
        "/v1/evaluations",
        {"json": {"A": I2, "B": [[0.0], [1.0]]}},
        422,
        "K",
    ),
    (
        "an evaluation of another tenant's or no fit",
        "POST",
        "/v1/evaluations",
        {"json": {"fit_id": "fit_00000000000000000000000000000000"}},
        404,
        "fit_id",
    ),
    (
        "a fit listing filter that is not FIELD OP VALUE",
        "GET",
        "/v1/fits?filter=worst_case_cost",
        {},
        422,
        "filter",
    ),
    ("a fit listing filter on no field", "GET", "/v1/fits?filter=colour%3Dred", {}, 422, "filter"),
    (
        "a fit listing filter on a matrix of the spec",
        "GET",
        "/v1/fits?filter=spec.known%3D1",
        {},
        422,
        "filter",
    ),
    ("a number filter compared with a word", "GET", "/v1/fits?filter=spec.seed%3Dabc", {}, 422, "filter"),
    ("a filter against infinity", "GET", "/v1/fits?filter=train_loss%3Cinf", {}, 422, "filter"),
    ("a filter against NaN", "GET", "/v1/fits?filter=train_loss%3Dnan", {}, 422, "filter"),
    (
        "a filter against a number past float64",
        "GET",
        "/v1/fits?filter=train_loss%3C1e400",
        {},
        422,
        "filter",
    ),
    ("a word filter compared by order", "GET", "/v1/fits?filter=spec.loss%3Caction", {}, 422, "filter"),
    ("a fit listing sort on no field", "GET", "/v1/fits?sort=-colour", {}, 422, "sort"),
    ("a NUL in a repeated tag, not the last", "GET", "/v1/fits?tag=%00&tag=a", {}, 422, "tag"),
    ("a NUL in a repeated filter", "GET", "/v1/fits?filter=a&filter=spec.loss%3D%00", {}, 422, "filter"),
    ("a batch listing sort that is not one", "GET", "/v1/batches?sort=fits", {}, 422, "sort"),
    ("a summary best by no metric", "GET", "/v1/batches/$BATCH/summary?best_by=colour", {}, 422, "best_by"),
    ("a controller in no format", "GET", "/v1/fits/$FIT/controller?format=xlsx", {}, 422, "format"),
    ("a tag that is empty", "PATCH", "/v1/fits/$FIT", {"json": {"tags": [""]}}, 422, "tags[0]"),
    ("a tag with spaces around it", "PATCH", "/v1/fits/$FIT", {"json": {"tags": [" a"]}}, 422, "tags[0]"),
    ("too many tags", "PATCH", "/v1/fits/$FIT", {"json": {"tags": [str(i) for i in range(21)]}}, 422, "tags"),
    ("a label that is not one", "PATCH", "/v1/fits/$FIT", {"json": {"colour": "red"}}, 422, "colour"),
    ("notes with a NUL", "PATCH", "/v1/batches/$BATCH", {"json": {"notes": "a\u0000b"}}, 422, "notes"),
    ("a name too long", "POST", "/v1/fits", {"json": fit(name="x" * 201)}, 422, "name"),
    (
        "an evaluation beyond the state limit",
        "POST",
        "/v1/evaluations",
        {"json": {"K": [[0.0] * 21], "A": [[0.0] * 21] * 21, "B": [[1.0]] * 21}},
        422,
        "A",
    ),
    (
        "an evaluation of a nominal model beyond the state limit",
        "POST",
        "/v1/evaluations",
        {"json": {"K": [[0.0] * 30], "A_bar": [[0.0] * 30] * 30, "B_bar": [[1.0]] * 30}},
        422,
        "A_bar",
    ),
    (
        "an evaluation beyond the input limit",
        "POST",
        "/v1/evaluations",
        {"json": {"K": [[0.0, 0.0]] * 21, "A": I2, "B": [[1.0] * 21] * 2}},
        422,
        "K",
    ),
    # Queries and headers
    ("page size of 0", "GET", "/v1/fits?page_size=0", {}, 422, "page_size"),
    ("a page token not issued here", "GET", "/v1/fits?page_token=abc", {}, 422, "page_token"),
    (
        "a page token past any offset (21 digits)",
        "GET",
        "/v1/fits?page_token=OTk5OTk5OTk5OTk5OTk5OTk5OTk5",
        {},
        422,
        "page_token",
    ),
    (
        "a page token spelling an offset another way (' 10')",
        "GET",
        "/v1/fits?page_token=IDEw",
        {},
        422,
        "page_token",
    ),
    (
        "a page token with bytes after its padding",
        "GET",
        "/v1/fits?page_token=MA%3D%3DMA%3D%3D",
        {},
        422,
        "page_token",
    ),
    ("an unknown state filter", "GET", "/v1/fits?state=sleeping", {}, 422, "state"),
    (
        "an idempotency key reused for another body",
        "POST",
        "/v1/datasets",
        {"json": dataset(name="y"), "headers": {"Idempotency-Key": "$USED_KEY"}},
        422,
        "Idempotency-Key",
    ),
]


@pytest.fixture(scope="module")
def environment(tmp_path_factory):
    url = f"sqlite:///{tmp_path_factory.mktemp('catalogue') / 'rlqr.db'}"
    upgrade(url)
    database = Database(url)
    with database.session() as session:
        alice = {"Authorization": f"Bearer {create_key(session, 'alice')}"}
        bob = {"Authorization": f"Bearer {create_key(session, 'bob')}"}
    settings = Settings(database_url=url, evaluation_processes=0, **LIMITS)  # evaluations in a thread
    with TestClient(create_app(settings, database)) as client:
        ours = client.post("/v1/datasets", json=dataset(), headers=alice | {"Idempotency-Key": "used"}).json()
        theirs = client.post("/v1/datasets", json=dataset(), headers=bob).json()
        queued = client.post("/v1/fits", json=fit(dataset_id=ours["id"], tags=["kept"]), headers=alice).json()
        batch = client.post(
            "/v1/batches", json={"fits": [fit(dataset_id=ours["id"])], "tags": ["kept"]}, headers=alice
        )
        placeholders = {
            "$DATASET": ours["id"],
            "$BOBS_DATASET": theirs["id"],
            "$USED_KEY": "used",
            "$FIT": queued["id"],
            "$BATCH": batch.json()["id"],
        }
        yield client, database, alice, placeholders, snapshot(database)


def snapshot(database) -> tuple:
    """Every row of every table, for an exact before / after comparison."""
    tables = (
        Tenant,
        ApiKey,
        Dataset,
        DatasetTrajectory,
        Fit,
        FitTag,
        Batch,
        BatchTag,
        Evaluation,
        IdempotencyRecord,
    )
    with database.session() as session:
        return tuple(
            tuple(sorted(str(columns(row)) for row in session.scalars(select(table)))) for table in tables
        ) + tuple(session.scalar(select(func.count()).select_from(t)) for t in tables)


def columns(row) -> list:
    return sorted((column.key, getattr(row, column.key)) for column in row.__table__.columns)


def substitute(value, placeholders):
    text = json.dumps(value)
    for placeholder, actual in placeholders.items():
        text = text.replace(placeholder, actual)
    return json.loads(text)


def test_the_catalogue_has_at_least_forty_named_cases():
    names = [case[0] for case in CATALOGUE]
    assert len(names) >= 40 and len(set(names)) == len(names)


@pytest.mark.parametrize(
    ("method", "path", "request_", "status", "field"),
    [c[1:] for c in CATALOGUE],
    ids=[c[0] for c in CATALOGUE],
)
def test_bad_input_is_refused_naming_the_field(environment, method, path, request_, status, field):
    client, database, alice, placeholders, before = environment
    request_ = dict(request_)
    headers = alice | substitute(request_.pop("headers", {}), placeholders)
    if "json" in request_:  # serialised here: NaN and Infinity go out as the JSON numbers Python writes
        request_["content"] = json.dumps(substitute(request_.pop("json"), placeholders)).encode()
        headers["Content-Type"] = "application/json"
    response = client.request(method, path, headers=headers, **request_)
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith("application/problem+json")
    problem = response.json()
    assert problem["status"] == status and problem["detail"]
    assert field in [e["field"] for e in problem.get("errors", [])], problem
    assert snapshot(database) == before
