"""Demonstrations from files: NumPy .npz or CSV, turned into the JSON body's trajectories.

- .npz: `states` (N, T+1, n) and `actions` (N, T, m), or per trajectory `states_0`,
  `actions_0`, `states_1`, ... (lengths may differ).
- CSV with a header `trajectory,step,x1..xn,u1..um`: one row per step t = 0..T of each
  trajectory, in order; the u cells of each trajectory's last row (step T) are empty.
"""

import csv
import io
import zipfile

import numpy as np
from numpy.typing import ArrayLike

from app.schemas import TrajectoryIn
from app.services.validation import invalid


def parse(filename: str, content: bytes) -> list[TrajectoryIn]:
    """The trajectories of an uploaded file, by its name's extension."""
    if filename.lower().endswith(".npz"):
        return from_npz(content)
    if filename.lower().endswith(".csv"):
        return from_csv(content)
    raise invalid("file", "the name must end in .npz or .csv")


def _trajectory(states: ArrayLike, actions: ArrayLike, where: str) -> TrajectoryIn:
    try:
        return TrajectoryIn(
            states=np.asarray(states, dtype=float).tolist(), actions=np.asarray(actions, dtype=float).tolist()
        )
    except ValueError as error:
        raise invalid("file", f"{where}: {error}") from None


def from_npz(content: bytes) -> list[TrajectoryIn]:
    try:
        arrays = np.load(io.BytesIO(content), allow_pickle=False)
        names = set(arrays.files)
    except (ValueError, OSError, zipfile.BadZipFile) as error:
        raise invalid("file", f"not a readable .npz file ({error})") from None
    if {"states", "actions"} <= names:
        states, actions = arrays["states"], arrays["actions"]
        if states.ndim != 3 or actions.ndim != 3 or len(states) != len(actions):
            raise invalid("file", "states must be (N, T+1, n) and actions (N, T, m)")
        return [
            _trajectory(s, a, f"trajectory {i}") for i, (s, a) in enumerate(zip(states, actions, strict=True))
        ]
    count = len([n for n in names if n.startswith("states_")])
    if count == 0 or any(f"states_{i}" not in names or f"actions_{i}" not in names for i in range(count)):
        raise invalid("file", "expected arrays states and actions, or states_0, actions_0, states_1, ...")
    return [
        _trajectory(arrays[f"states_{i}"], arrays[f"actions_{i}"], f"trajectory {i}") for i in range(count)
    ]


def from_csv(content: bytes) -> list[TrajectoryIn]:
    try:
        rows = list(csv.reader(io.StringIO(content.decode("utf-8"))))
    except (UnicodeDecodeError, csv.Error) as error:
        raise invalid("file", f"not a readable CSV file ({error})") from None
    if not rows or rows[0][:2] != ["trajectory", "step"]:
        raise invalid("file", "the CSV header must start with trajectory,step")
    header = rows[0]
    x_columns = [i for i, name in enumerate(header) if name.startswith("x")]
    u_columns = [i for i, name in enumerate(header) if name.startswith("u")]
    if not x_columns or not u_columns:
        raise invalid("file", "the CSV header needs x1.. and u1.. columns")
    grouped: dict[str, list[list[str]]] = {}
    for line, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise invalid("file", f"line {line}: {len(row)} cells, the header has {len(header)}")
        grouped.setdefault(row[0], []).append(row)
    trajectories = []
    for name, steps in grouped.items():
        try:
            states = [[float(row[i]) for i in x_columns] for row in steps]
            actions = [[float(row[i]) for i in u_columns] for row in steps[:-1]]
        except ValueError as error:
            raise invalid("file", f"trajectory {name}: {error}") from None
        if any(row[i] != "" for row in steps[-1:] for i in u_columns):
            raise invalid("file", f"trajectory {name}: the last step's u cells must be empty")
        trajectories.append(_trajectory(states, actions, f"trajectory {name}"))
    return trajectories
