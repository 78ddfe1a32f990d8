"""Demonstrations from files: NumPy .npz or CSV, turned into the JSON body's trajectories.

- .npz: `states` (N, T+1, n) and `actions` (N, T, m), or per trajectory `states_0`,
  `actions_0`, `states_1`, ... (lengths may differ); no other arrays.
- CSV (UTF-8, a byte-order mark allowed) with the header `trajectory,step,x1..xn,u1..um`: one
  row per step t = 0..T of each trajectory, its steps in order; the u cells of each
  trajectory's last row (step T) are empty.

What a file makes the service hold is bounded before it is held: an .npz array's type and
shape are read from its header, and checked against the limits, before its data is
decompressed, and no more data is read than the header declares (a small archive cannot
inflate into gigabytes); a CSV is refused at the first row past the limits.
"""

import csv
import io
import math
import zipfile
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from pydantic import ValidationError

from app.core.config import Settings
from app.schemas import TrajectoryIn
from app.services.validation import invalid

NPY_HEADER_MAX_BYTES = 10_000  # NumPy's own default guard; real headers are ~100 bytes
REAL_KINDS = "iuf"  # signed and unsigned integers, floating point: no bool, complex or text
ECHO_MAX_CHARS = 40  # of a user's string quoted back in an error


def parse(filename: str, content: bytes, settings: Settings) -> list[TrajectoryIn]:
    """The trajectories of an uploaded file, by its name's extension."""
    if filename.lower().endswith(".npz"):
        return from_npz(content, settings)
    if filename.lower().endswith(".csv"):
        return from_csv(content, settings)
    raise invalid("file", "the name must end in .npz or .csv")


# --- .npz ---------------------------------------------------------------------------------


@contextmanager
def _reading(what: str) -> Iterator[None]:
    """Every way a damaged archive or array fails to read, as one clear refusal."""
    try:
        yield
    except (
        ValueError,  # a bad .npy magic or header, data shorter than the header declares
        EOFError,
        OSError,
        zipfile.BadZipFile,  # includes a CRC mismatch
        zlib.error,
        NotImplementedError,  # a compression method zipfile lacks
        RuntimeError,  # an encrypted member
    ) as error:
        raise invalid("file", f"{what}: not readable ({error})") from None


@dataclass(frozen=True)
class _Header:
    shape: tuple[int, ...]
    dtype: np.dtype[np.generic]


def _npy_header(archive: zipfile.ZipFile, member: str) -> _Header:
    with _reading(member), archive.open(member) as stream:
        version = np.lib.format.read_magic(stream)
        if version == (1, 0):
            # numpy < 2.4's stubs (numba pins numpy below 2.4) omit max_header_size, which these
            # functions take since numpy 1.24.
            shape, _, dtype = np.lib.format.read_array_header_1_0(  # type: ignore[call-arg]
                stream, max_header_size=NPY_HEADER_MAX_BYTES
            )
        elif version == (2, 0):
            shape, _, dtype = np.lib.format.read_array_header_2_0(  # type: ignore[call-arg]
                stream, max_header_size=NPY_HEADER_MAX_BYTES
            )
        else:
            raise invalid("file", f"{member}: .npy format version {version} is not supported (1.0 or 2.0)")
    if dtype.kind not in REAL_KINDS:
        raise invalid("file", f"{member}: dtype {dtype} is not real numbers (integers or floats)")
    return _Header(tuple(shape), dtype)


def _npy_data(archive: zipfile.ZipFile, member: str) -> NDArray[np.float64]:
    with _reading(member), archive.open(member) as stream:
        array = np.lib.format.read_array(  # type: ignore[call-arg]  # numpy < 2.4's stubs, as above
            stream, allow_pickle=False, max_header_size=NPY_HEADER_MAX_BYTES
        )
    return np.asarray(array, dtype=np.float64)


@dataclass
class _Budget:
    """Counts the numbers a file holds against the dataset limit, before they are read."""

    limit: int
    counted: int = field(default=0)

    def take(self, count: int) -> None:
        self.counted += count
        if self.counted > self.limit:
            raise invalid("file", f"more than {self.limit} numbers in the dataset")


def _check_shape(header: _Header, member: str, dims: str, limits: tuple[int, ...]) -> None:
    """`dims` names the expected axes, e.g. "(N, T+1, n)"; each axis at most its limit."""
    if len(header.shape) != len(limits):
        raise invalid("file", f"{member} has shape {header.shape}; it must be {dims}")
    for size, limit in zip(header.shape, limits, strict=True):
        if size > limit:
            raise invalid("file", f"{member} has shape {header.shape}; {dims} may be at most {limits}")


def _layout(names: set[str]) -> list[tuple[str, str]]:
    """(states, actions) member names per group: one stacked pair, or one pair per trajectory."""
    if {"states", "actions"} & names:
        pairs = [("states", "actions")]
    else:
        pairs = [
            (f"states_{i}", f"actions_{i}") for i in range(sum(1 for n in names if n.startswith("states_")))
        ]
    expected = {name for pair in pairs for name in pair}
    if not pairs or names != expected:
        unexpected = sorted(names - expected)[:5]
        missing = sorted(expected - names)[:5]
        raise invalid(
            "file",
            "expected arrays states and actions, or states_0, actions_0, states_1, ..."
            + (f"; unexpected: {', '.join(_echo(n) for n in unexpected)}" if unexpected else "")
            + (f"; missing: {', '.join(missing)}" if missing else ""),
        )
    return pairs


def from_npz(content: bytes, settings: Settings) -> list[TrajectoryIn]:
    with _reading("the .npz file"):
        archive = zipfile.ZipFile(io.BytesIO(content))
        members = archive.namelist()
    if len(members) > 2 * settings.max_trajectories:
        raise invalid("file", f"{len(members)} arrays; at most {2 * settings.max_trajectories}")
    if len(set(members)) != len(members):
        raise invalid("file", "an array name appears twice in the archive")
    if any(not member.endswith(".npy") for member in members):
        raise invalid("file", "every member of the .npz must be a .npy array")
    pairs = _layout({member.removesuffix(".npy") for member in members})
    stacked = pairs == [("states", "actions")]
    length, n, m = settings.max_trajectory_length, settings.max_state_dim, settings.max_action_dim
    budget = _Budget(settings.max_dataset_values)
    for states_name, actions_name in pairs:
        states = _npy_header(archive, f"{states_name}.npy")
        actions = _npy_header(archive, f"{actions_name}.npy")
        if stacked:
            _check_shape(states, "states", "(N, T+1, n)", (settings.max_trajectories, length + 1, n))
            _check_shape(actions, "actions", "(N, T, m)", (settings.max_trajectories, length, m))
            if states.shape[0] != actions.shape[0]:
                raise invalid(
                    "file", f"{states.shape[0]} trajectories of states but {actions.shape[0]} of actions"
                )
        else:
            _check_shape(states, states_name, "(T+1, n)", (length + 1, n))
            _check_shape(actions, actions_name, "(T, m)", (length, m))
        budget.take(math.prod(states.shape) + math.prod(actions.shape))
    if stacked:
        all_states, all_actions = _npy_data(archive, "states.npy"), _npy_data(archive, "actions.npy")
        return [
            _trajectory(s, a, f"trajectory {i}")
            for i, (s, a) in enumerate(zip(all_states, all_actions, strict=True))
        ]
    return [
        _trajectory(_npy_data(archive, f"{s}.npy"), _npy_data(archive, f"{a}.npy"), f"trajectory {i}")
        for i, (s, a) in enumerate(pairs)
    ]


def _trajectory(states: NDArray[np.float64], actions: NDArray[np.float64], where: str) -> TrajectoryIn:
    for name, values in (("states", states), ("actions", actions)):
        bad = np.argwhere(~np.isfinite(values))
        if len(bad):
            index = tuple(int(i) for i in bad[0])
            raise invalid("file", f"{where}: {name}{list(index)} is {values[index]}; numbers must be finite")
    return _trajectory_in(states.tolist(), actions.tolist(), where)


def _trajectory_in(states: list[list[float]], actions: list[list[float]], where: str) -> TrajectoryIn:
    """The trajectory as the JSON body's, refused naming `file` where it is not one (a file cut
    after a trajectory's first step left one state and no action: that was a 500)."""
    if not actions:
        raise invalid("file", f"{where}: a trajectory needs at least two steps (one action)")
    try:
        return TrajectoryIn(states=states, actions=actions)
    except ValidationError as error:
        raise invalid("file", f"{where}: {error.errors()[0]['msg']}") from None


# --- CSV ----------------------------------------------------------------------------------


def _echo(text: str) -> str:
    """A user's string, quoted and cut short, for an error message."""
    return repr(text if len(text) <= ECHO_MAX_CHARS else text[:ECHO_MAX_CHARS] + "...")


def _header_columns(header: list[str], settings: Settings) -> tuple[int, int]:
    """n and m of a header `trajectory,step,x1..xn,u1..um`."""
    names = [name.strip() for name in header]
    n = sum(1 for name in names if name.startswith("x"))
    m = len(names) - 2 - n
    expected = [
        "trajectory",
        "step",
        *(f"x{i}" for i in range(1, n + 1)),
        *(f"u{i}" for i in range(1, m + 1)),
    ]
    if names != expected or n == 0 or m == 0:
        raise invalid(
            "file", f"the CSV header must be trajectory,step,x1..xn,u1..um; got {_echo(','.join(header))}"
        )
    if n > settings.max_state_dim or m > settings.max_action_dim:
        raise invalid(
            "file",
            f"{n} states and {m} inputs; at most {settings.max_state_dim} and {settings.max_action_dim}",
        )
    return n, m


def _number(cell: str, line: int, column: str) -> float:
    try:
        value = float(cell)
    except ValueError:
        raise invalid("file", f"line {line}, {column}: {_echo(cell)} is not a number") from None
    if not math.isfinite(value):
        raise invalid("file", f"line {line}, {column}: {_echo(cell)}; numbers must be finite")
    return value


@dataclass
class _CsvTrajectory:
    states: list[list[float]] = field(default_factory=list)
    actions: list[list[float]] = field(default_factory=list)
    last_line_without_action: int | None = None  # the step that ended it, if one has


def from_csv(content: bytes, settings: Settings) -> list[TrajectoryIn]:
    try:
        text = content.decode("utf-8-sig")  # spreadsheets often write a byte-order mark
    except UnicodeDecodeError as error:
        raise invalid("file", f"not UTF-8 text ({error})") from None
    rows = csv.reader(io.StringIO(text, newline=""))
    try:
        header = next(rows, None)
        if header is None:
            raise invalid("file", "the CSV file is empty")
        n, m = _header_columns(header, settings)
        x_names, u_names = header[2 : 2 + n], header[2 + n :]
        budget = _Budget(settings.max_dataset_values)
        grouped: dict[str, _CsvTrajectory] = {}
        for line, row in enumerate(rows, start=2):
            if not row:
                continue  # a blank line, as at the end of many files
            if len(row) != len(header):
                raise invalid("file", f"line {line}: {len(row)} cells, the header has {len(header)}")
            name, step = row[0], row[1].strip()
            trajectory = grouped.get(name)
            if trajectory is None:
                if len(grouped) == settings.max_trajectories:
                    raise invalid("file", f"more than {settings.max_trajectories} trajectories")
                trajectory = grouped[name] = _CsvTrajectory()
            _append_step(trajectory, row, line, step, settings, x_names, u_names)
            budget.take(n + m)
    except csv.Error as error:
        raise invalid("file", f"not a readable CSV file ({error})") from None
    if not grouped:
        raise invalid("file", "the CSV file has a header but no rows")
    trajectories = []
    for name, trajectory in grouped.items():
        if trajectory.last_line_without_action is None:
            raise invalid("file", f"trajectory {_echo(name)}: the last step's u cells must be empty")
        trajectories.append(
            _trajectory_in(trajectory.states, trajectory.actions, f"trajectory {_echo(name)}")
        )
    return trajectories


def _append_step(
    trajectory: _CsvTrajectory,
    row: list[str],
    line: int,
    step: str,
    settings: Settings,
    x_names: list[str],
    u_names: list[str],
) -> None:
    expected = len(trajectory.states)
    if trajectory.last_line_without_action is not None:
        raise invalid(
            "file",
            f"line {line}: trajectory {_echo(row[0])} ended at line {trajectory.last_line_without_action}"
            " (its u cells were empty)",
        )
    if step != str(expected):
        raise invalid("file", f"line {line}: step {_echo(step)}, expected {expected} (steps in order from 0)")
    if expected > settings.max_trajectory_length:
        raise invalid("file", f"line {line}: more than {settings.max_trajectory_length} steps")
    x_cells, u_cells = row[2 : 2 + len(x_names)], row[2 + len(x_names) :]
    trajectory.states.append([_number(c, line, x) for c, x in zip(x_cells, x_names, strict=True)])
    if all(cell.strip() == "" for cell in u_cells):
        trajectory.last_line_without_action = line
    else:
        trajectory.actions.append([_number(c, line, u) for c, u in zip(u_cells, u_names, strict=True)])
