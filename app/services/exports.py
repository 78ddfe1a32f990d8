"""Results as files: a controller as NumPy, MATLAB or JSON, a batch summary as CSV."""

import csv
import io
import json
from enum import StrEnum
from typing import Any

import numpy as np

from app.metrics import Metric
from app.schemas import BatchSummary, ControllerOut

# The controller's matrices and numbers, under the names the API gives them.
CONTROLLER_ARRAYS = ("K", "A_bar", "B_bar", "D", "Q", "R", "sigma")


class ControllerFormat(StrEnum):
    JSON = "json"
    NPZ = "npz"
    MAT = "mat"


class SummaryFormat(StrEnum):
    JSON = "json"
    CSV = "csv"


MEDIA_TYPES = {
    ControllerFormat.JSON: "application/json",
    ControllerFormat.NPZ: "application/x-npz",
    ControllerFormat.MAT: "application/x-matlab-data",
}


def controller_arrays(controller: ControllerOut) -> dict[str, Any]:
    """K, A_bar, B_bar, Q, R as float64 arrays, D and sigma when the controller has them, what
    says how to read them (partial, worst-case cost, spectral radius), and the recommended
    candidate's gain (K_recommended) and name (recommended) when the result has candidates."""
    arrays: dict[str, Any] = {}
    for name in CONTROLLER_ARRAYS:
        value = getattr(controller, name)
        if value is not None:
            arrays[name] = np.asarray(value, dtype=np.float64)
    arrays["partial"] = np.asarray(controller.partial)
    arrays["spectral_radius"] = np.asarray(controller.spectral_radius, dtype=np.float64)
    if controller.worst_case_cost is not None:
        arrays["worst_case_cost"] = np.asarray(controller.worst_case_cost, dtype=np.float64)
    robustness = controller.robustness
    if robustness is not None:
        chosen = next(c for c in robustness.candidates if c.name == robustness.recommended)
        arrays["recommended"] = np.asarray(robustness.recommended)
        if chosen.K is not None:
            arrays["K_recommended"] = np.asarray(chosen.K, dtype=np.float64)
    return arrays


def controller_file(controller: ControllerOut, format: ControllerFormat) -> bytes:
    """The controller as a file: `.npz` (numpy.load), `.mat` (MATLAB's load, scipy.io.loadmat;
    u = K x as everywhere here) or the JSON of the API's answer."""
    if format is ControllerFormat.JSON:
        return controller.model_dump_json(indent=1).encode()
    buffer = io.BytesIO()
    arrays = controller_arrays(controller)
    if format is ControllerFormat.NPZ:
        np.savez(buffer, **arrays)
    else:
        from scipy.io import savemat

        savemat(buffer, arrays | {"fit_id": controller.fit_id, "layer": controller.layer}, oned_as="column")
    return buffer.getvalue()


# The summary's columns after the swept fields: its metrics and how many iterations each fit ran.
SUMMARY_COLUMNS = (*Metric, "iterations")


# A text cell a spreadsheet would read as a formula (=HYPERLINK(...), +SUM(1,1), @SUM(A1), or
# after a tab or a carriage return) is written with a leading apostrophe, which the spreadsheet
# shows as text; numbers, which can start with - too, are written as they are.
_FORMULA_STARTS = ("=", "+", "-", "@", "\t", "\r")


def _cell(value: Any) -> Any:
    return f"'{value}" if isinstance(value, str) and value.startswith(_FORMULA_STARTS) else value


def summary_csv(summary: BatchSummary) -> str:
    """One line per fit: id, name, state, each swept field, the metrics, whether it is the best,
    and K as JSON (a matrix in one cell); text that reads as a formula is written as text."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["fit_id", "name", "state", *summary.swept, *SUMMARY_COLUMNS, "best", "K"])
    for row in summary.rows:
        values = [
            json.dumps(row.values.get(name))
            if isinstance(row.values.get(name), (list, dict))
            else row.values.get(name)
            for name in summary.swept
        ]
        metrics = [getattr(row, name) for name in SUMMARY_COLUMNS]
        best = row.fit_id == summary.best_fit_id
        cells = [row.fit_id, row.name or "", row.state, *values, *metrics, best, json.dumps(row.K)]
        writer.writerow([_cell(cell) for cell in cells])
    return out.getvalue()
