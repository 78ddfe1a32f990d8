"""`Client`: the rlqr service's API as Python methods, for notebooks and scripts.

    from rlqr_client import Client

    client = Client("http://127.0.0.1:8000")  # the key: see rlqr_client.keys.resolve_key
    dataset = client.create_dataset("demo", trajectories=zip(states, actions))
    fit = client.submit(dataset["id"], layer="dare", iterations=50, tags=["tour"])
    fit = client.wait(fit["id"])  # a progress bar; FitFailed / FitCancelled / NoWorkerError
    K = client.controller(fit["id"])["K"]

Every method returns the service's JSON as a typed dict (`rlqr_client.models`) and raises
`rlqr_client.errors` exceptions: `ProblemError` (and `NotFound`, `Invalid`, ...) for an error
answer, `ConnectionFailed` when the service cannot be reached. Matrices may be given as nested
lists or as anything with `tolist()` (NumPy arrays, torch tensors); this package needs neither.
"""

from __future__ import annotations

import json
import math
import os
import re
import time
import warnings
from collections.abc import Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, cast

import httpx

from rlqr_client.errors import (
    PROBLEM_CLASSES,
    ConnectionFailed,
    FitCancelled,
    FitFailed,
    Invalid,
    NoWorkerError,
    NoWorkerWarning,
    ProblemError,
    WaitTimeout,
    _RetryLater,
)
from rlqr_client.keys import resolve_key
from rlqr_client.models import (
    TERMINAL_STATES,
    BatchCreatedJSON,
    BatchDetailJSON,
    BatchJSON,
    BatchSummaryJSON,
    CandidateJSON,
    ControllerJSON,
    DatasetJSON,
    EvaluationJSON,
    ExportFormat,
    FitEventJSON,
    FitJSON,
    FitState,
    Layer,
    MatrixLike,
    MetricJSON,
)

DEFAULT_URL = "http://127.0.0.1:8000"
URL_ENVIRONMENT = "RLQR_URL"
EXPORT_FORMATS: tuple[ExportFormat, ...] = ("npz", "json", "mat")
GET_RETRIES = 3  # a GET answered 429 or 503 is retried this often, after Retry-After
MAX_RETRY_WAIT_SECONDS = 10.0
__version__ = "0.1.0"


def default_url() -> str:
    """`RLQR_URL`, or the address `rlqr serve` listens on by default."""
    return os.environ.get(URL_ENVIRONMENT) or DEFAULT_URL


def jsonable(value: Any) -> Any:
    """`value` with arrays and tensors (anything with `tolist()`) turned into lists, recursively."""
    if hasattr(value, "tolist") and not isinstance(value, str | bytes):
        return value.tolist()
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    return value


def _reason(error: httpx.TransportError) -> str:
    """A transport error as a few words: `connection refused`, `name or service not known`, ..."""
    if isinstance(error, httpx.ConnectTimeout):
        return "timed out connecting"
    if isinstance(error, httpx.TimeoutException):
        return "no answer in time (the timeout)"
    text = str(error) or type(error).__name__
    text = re.sub(r"^\[Errno -?\d+\]\s*", "", text.splitlines()[-1] if text.strip() else text)
    if isinstance(error, httpx.RemoteProtocolError | httpx.ReadError | httpx.WriteError):
        return f"the connection broke ({text})"
    return text[:1].lower() + text[1:]


def _problem(response: httpx.Response) -> ProblemError:
    """The exception for an error answer: its problem+json body, or what there is of one."""
    try:
        body = response.json()
    except ValueError:
        body = None
    if not isinstance(body, dict):
        body = {"title": response.reason_phrase, "detail": " ".join(response.text.split())[:300]}
    errors = body.get("errors") if isinstance(body.get("errors"), list) else []
    cls = PROBLEM_CLASSES.get(response.status_code, ProblemError)
    return cls(
        status=response.status_code,
        title=str(body.get("title") or response.reason_phrase),
        detail=str(body.get("detail") or ""),
        errors=errors,
        problem=body,
        headers=response.headers,
    )


def _matrix(value: MatrixLike, field: str) -> list[list[float]]:
    """The rows of `value`, refused as the service would refuse them (`Invalid`, naming the
    entry) where a number is not finite: JSON cannot carry NaN or infinity."""
    rows = [list(row) for row in jsonable(value)]
    for i, row in enumerate(rows):
        for j, number in enumerate(row):
            if isinstance(number, float) and not math.isfinite(number):
                where = f"{field}[{i}][{j}]"
                raise Invalid(
                    422,
                    "Invalid request",
                    f"{where} is {number}: numbers must be finite",
                    errors=[{"field": where, "message": "Input should be a finite number"}],
                )
    return rows


def _trajectory(item: Any, index: int) -> dict[str, Any]:
    """{"states", "actions"} from a mapping with those keys or a (states, actions) pair."""
    states, actions = (item["states"], item["actions"]) if isinstance(item, Mapping) else item
    field = f"trajectories[{index}]"
    return {"states": _matrix(states, f"{field}.states"), "actions": _matrix(actions, f"{field}.actions")}


def _export_format(path: Path, format: ExportFormat | None) -> ExportFormat:
    if format is not None:
        return format
    suffix = path.suffix.lstrip(".").lower()
    if suffix not in EXPORT_FORMATS:
        raise ValueError(
            f"cannot tell the format from the name {path.name!r}: give one of {', '.join(EXPORT_FORMATS)}"
        )
    return suffix


class Client:
    """A connection to an rlqr service.

    `url`: the service (default `RLQR_URL` or http://127.0.0.1:8000). `key`: the API key; if
    None, `resolve_key` finds it (`RLQR_KEY`, `RLQR_KEY_FILE`, the user's config directory,
    `./rlqr-default.key`) and raises `KeyNotFound` if none is anywhere. `timeout`: seconds for
    each request. Use it as a context manager, or call `close()`, to release its connections.
    """

    def __init__(
        self,
        url: str | None = None,
        key: str | None = None,
        timeout: float = 60.0,
        *,
        key_file: str | os.PathLike[str] | None = None,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        self.url = (url or default_url()).rstrip("/")
        self.timeout = timeout
        self._http = httpx.Client(
            base_url=self.url,
            headers={
                "Authorization": f"Bearer {resolve_key(key, key_file)}",
                "User-Agent": f"rlqr-client/{__version__}",
            },
            timeout=timeout,
            transport=transport,
        )

    def __repr__(self) -> str:
        return f"Client({self.url!r})"

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    # -- requests ---------------------------------------------------------------------------

    def _send(self, method: str, path: str, **options: Any) -> httpx.Response:
        """The answer to one request, an exception for an error answer or no answer at all;
        a GET answered 429 or 503 is tried again after Retry-After (`GET_RETRIES` times)."""
        for attempt in range(GET_RETRIES + 1):
            try:
                response = self._http.request(method, path, **options)
            except httpx.TransportError as error:
                raise ConnectionFailed(self.url, _reason(error)) from None
            if not response.is_error:
                return response
            problem = _problem(response)
            if method != "GET" or attempt == GET_RETRIES or not isinstance(problem, _RetryLater):
                raise problem
            wait = problem.retry_after
            time.sleep(min(1.0 if wait is None else max(wait, 0.0), MAX_RETRY_WAIT_SECONDS))
        raise AssertionError("unreachable")

    def _json(self, method: str, path: str, **options: Any) -> Any:
        return self._send(method, path, **options).json()

    def _paged(self, path: str, params: Mapping[str, Any], limit: int | None) -> list[Any]:
        """The items of a paged listing, following `next_page_token` until `limit` (None: all)."""
        params = {k: v for k, v in params.items() if v is not None and v != [] and v != ()}
        items: list[Any] = []
        token: str | None = None
        while limit is None or len(items) < limit:
            page_size = None if limit is None else min(limit - len(items), 500)
            query = (
                params
                | ({"page_size": page_size} if page_size else {})
                | ({"page_token": token} if token else {})
            )
            page = self._json("GET", path, params=query)
            items += page["items"]
            token = page.get("next_page_token")
            if not token:
                break
        return items if limit is None else items[:limit]

    @staticmethod
    def _idempotency(key: str | None) -> dict[str, str]:
        return {"Idempotency-Key": key} if key else {}

    # -- datasets ---------------------------------------------------------------------------

    def create_dataset(
        self,
        name: str,
        trajectories: Iterable[Any],
        ground_truth: Mapping[str, Any] | None = None,
        *,
        idempotency_key: str | None = None,
    ) -> DatasetJSON:
        """A dataset of demonstrations. Each trajectory is a `(states, actions)` pair or a mapping
        with those keys: states x_0..x_T as T+1 rows of n numbers, actions u_0..u_(T-1) as T rows
        of m. From arrays `X` (N, T+1, n) and `U` (N, T, m): `trajectories=zip(X, U)`.
        `ground_truth` (synthetic data): A_bar, B_bar, D, sigma and optionally Q, R, K."""
        body: dict[str, Any] = {
            "name": name,
            "trajectories": [_trajectory(t, i) for i, t in enumerate(trajectories)],
        }
        if ground_truth is not None:
            body["ground_truth"] = jsonable(ground_truth)
        return cast(
            DatasetJSON,
            self._json("POST", "/v1/datasets", json=body, headers=self._idempotency(idempotency_key)),
        )

    def upload_dataset(self, file: str | os.PathLike[str], name: str | None = None) -> DatasetJSON:
        """A dataset from a `.npz` or `.csv` file (formats: docs/uploads.md); `name`: the file's
        name without its suffix if not given."""
        path = Path(file)
        with path.open("rb") as content:
            return cast(
                DatasetJSON,
                self._json(
                    "POST",
                    "/v1/datasets/upload",
                    data={"name": name or path.stem},
                    files={"file": (path.name, content)},
                ),
            )

    def list_datasets(self, *, limit: int | None = 100) -> list[DatasetJSON]:
        """This tenant's datasets, newest first, at most `limit` (None: all)."""
        return self._paged("/v1/datasets", {}, limit)

    def get_dataset(self, dataset_id: str) -> DatasetJSON:
        return cast(DatasetJSON, self._json("GET", f"/v1/datasets/{dataset_id}"))

    def delete_dataset(self, dataset_id: str) -> None:
        """Deletes it with its finished fits; `Conflict` while a fit of it is queued or running."""
        self._send("DELETE", f"/v1/datasets/{dataset_id}")

    # -- fits -------------------------------------------------------------------------------

    def submit(
        self,
        dataset_id: str | None = None,
        spec: Mapping[str, Any] | None = None,
        *,
        name: str | None = None,
        tags: Sequence[str] | None = None,
        notes: str | None = None,
        idempotency_key: str | None = None,
        **fields: Any,
    ) -> FitJSON:
        """Queues a fit of a dataset: `spec` (a mapping, the fields of docs/fitting.md) and/or
        those fields as keywords (`layer="dare", iterations=50`); keywords win. The fit comes
        back queued: `wait` follows it."""
        body = jsonable(dict(spec or {}) | fields)
        extra = {"dataset_id": dataset_id, "name": name, "tags": list(tags) if tags is not None else None}
        body |= {k: v for k, v in (extra | {"notes": notes}).items() if v is not None}
        return cast(
            FitJSON, self._json("POST", "/v1/fits", json=body, headers=self._idempotency(idempotency_key))
        )

    def get_fit(self, fit_id: str) -> FitJSON:
        return cast(FitJSON, self._json("GET", f"/v1/fits/{fit_id}"))

    def list_fits(
        self,
        *,
        state: FitState | None = None,
        layer: Layer | None = None,
        dataset_id: str | None = None,
        batch_id: str | None = None,
        tags: Sequence[str] = (),
        filters: Sequence[str] = (),
        sort: str | None = None,
        limit: int | None = 100,
    ) -> list[FitJSON]:
        """This tenant's fits, at most `limit` (None: all). `tags`: fits with every one of them;
        `filters`: "FIELD OP VALUE" strings, all of which must hold, FIELD a final metric
        (train_loss, validation_loss, worst_case_cost, validation_cost, spectral_radius; not
        duration_seconds) or `spec.<path>` (spec.optimizer.lr), OP one of = != < <= > >=;
        `sort`: such a field, created_at, name or state, "-" first for descending."""
        params = {
            "state": state,
            "layer": layer,
            "dataset_id": dataset_id,
            "batch_id": batch_id,
            "tag": list(tags),
            "filter": list(filters),
            "sort": sort,
        }
        return self._paged("/v1/fits", params, limit)

    def update_fit(
        self,
        fit_id: str,
        *,
        name: str | None = None,
        tags: Sequence[str] | None = None,
        notes: str | None = None,
    ) -> FitJSON:
        """Sets the fit's name, tags (the whole list) or notes; what is None is left as it is."""
        body = {"name": name, "tags": list(tags) if tags is not None else None, "notes": notes}
        return cast(
            FitJSON,
            self._json("PATCH", f"/v1/fits/{fit_id}", json={k: v for k, v in body.items() if v is not None}),
        )

    def cancel_fit(self, fit_id: str) -> FitJSON:
        """Cancels a queued fit at once, a running one within an iteration; `Conflict` if it has
        finished."""
        return cast(FitJSON, self._json("POST", f"/v1/fits/{fit_id}/cancel"))

    def delete_fit(self, fit_id: str) -> None:
        """Deletes it with its controller and metrics; `Conflict` while it runs."""
        self._send("DELETE", f"/v1/fits/{fit_id}")

    def controller(self, fit_id: str) -> ControllerJSON:
        """The fit's result: K and the rest (`partial` for a cancelled fit's last parameters);
        `NotFound` while it has none."""
        return cast(ControllerJSON, self._json("GET", f"/v1/fits/{fit_id}/controller"))

    def recommended_gain(self, fit_id: str) -> CandidateJSON:
        """The candidate gain the service recommends deploying (the controller's
        `robustness.recommended`, with the figures it was judged by); for a result stored before
        candidates existed, the learned gain alone."""
        controller = self.controller(fit_id)
        robustness = controller.get("robustness")
        if robustness:
            return next(c for c in robustness["candidates"] if c["name"] == robustness["recommended"])
        learned: CandidateJSON = {
            "name": "learned",
            "K": controller["K"],
            "action_error": controller["action_error"],
            "certified_worst_case_cost": None,
            "certificate_error": "stored before candidates existed",
            "stable_fraction": None,
            "cost_quantiles": None,
            "true_cost": None,
            "true_stable": None,
            "note": None,
        }
        return learned

    def controller_bytes(self, fit_id: str, format: ExportFormat = "npz") -> bytes:
        """The controller as a file's content: `npz` (numpy.load), `mat` (MATLAB, scipy.io) or
        `json`."""
        if format not in EXPORT_FORMATS:
            raise ValueError(f"format must be one of {EXPORT_FORMATS}, not {format!r}")
        return self._send("GET", f"/v1/fits/{fit_id}/controller", params={"format": format}).content

    def export_controller(
        self, fit_id: str, path: str | os.PathLike[str], format: ExportFormat | None = None
    ) -> Path:
        """Writes the controller to `path`, in `format` or the one its suffix names (.npz, .mat,
        .json); returns the path."""
        target = Path(path)
        target.write_bytes(self.controller_bytes(fit_id, _export_format(target, format)))
        return target

    def metrics(self, fit_id: str) -> list[MetricJSON]:
        """The loss history: one row per iteration run (training, validation, model losses)."""
        return cast(list[MetricJSON], self._json("GET", f"/v1/fits/{fit_id}/metrics")["items"])

    def loss_plot(self, fit_id: str) -> bytes:
        """The loss curves so far, a PNG."""
        return self._send("GET", f"/v1/fits/{fit_id}/plot.png").content

    def events(self, fit_id: str) -> Iterator[FitEventJSON]:
        """The fit's server-sent events as they come: `progress` ({state, iteration, total,
        losses}) while it runs, then one `end` ({state, error}) (or `revoked`, or `closing` when
        the server shuts down: call again to go on following the fit); the iterator ends with
        the stream."""
        timeout = httpx.Timeout(self.timeout, read=None)  # quiet while the fit waits in the queue
        try:
            with self._http.stream("GET", f"/v1/fits/{fit_id}/events", timeout=timeout) as response:
                if response.is_error:
                    response.read()
                    raise _problem(response)
                name, data = "message", []
                for line in response.iter_lines():
                    if line.startswith("event:"):
                        name = line[6:].strip()
                    elif line.startswith("data:"):
                        data.append(line[5:].strip())
                    elif not line and data:
                        yield FitEventJSON(event=name, data=json.loads("\n".join(data)))
                        name, data = "message", []
        except httpx.TransportError as error:
            raise ConnectionFailed(self.url, _reason(error)) from None

    def wait(
        self,
        fit_id: str,
        progress: bool = True,
        timeout: float | None = None,
        no_worker_warning_after: float | None = 30.0,
        poll_interval: float = 0.5,
    ) -> FitJSON:
        """Follows the fit to its end (a tqdm progress bar of its iterations if `progress`) and
        returns it once succeeded. Raises `FitFailed` (with the fit and its error) if it failed,
        `FitCancelled` if it was cancelled; after `timeout` seconds (None: no limit),
        `NoWorkerError` if it is still queued then, `WaitTimeout` if it runs. A fit still queued
        after `no_worker_warning_after` seconds gives one `NoWorkerWarning`."""
        started, warned = time.monotonic(), False
        bar = None
        try:
            while True:
                fit = self.get_fit(fit_id)
                state, done, total = fit["state"], fit["progress"]["iteration"], fit["progress"]["total"]
                if progress:
                    if bar is None:
                        bar = _progress_bar(fit)
                    bar.total = max(total, 1)
                    bar.n = done
                    phase = fit["progress"].get("phase")
                    bar.set_description_str(f"{state:>9}" + (f" ({phase})" if phase else ""), refresh=False)
                    bar.refresh()
                if state in TERMINAL_STATES:
                    break
                waited = time.monotonic() - started
                if state == "queued" and not warned and no_worker_warning_after is not None:
                    if waited >= no_worker_warning_after:
                        warnings.warn(self._queued_message(fit, waited), NoWorkerWarning, stacklevel=2)
                        warned = True
                if timeout is not None and waited >= timeout:
                    if state == "queued":
                        raise NoWorkerError(
                            f"the fit {fit_id} is still queued after {waited:.0f} s: no worker took it", fit
                        )
                    raise WaitTimeout(
                        f"the fit {fit_id} still runs after {waited:.0f} s ({done}/{total})", fit
                    )
                pause = poll_interval if timeout is None else min(poll_interval, max(timeout - waited, 0.01))
                time.sleep(pause)
        finally:
            if bar is not None:
                bar.close()
        if state == "failed":
            raise FitFailed(fit)
        if state == "cancelled":
            raise FitCancelled(fit)
        return fit

    def _queued_message(self, fit: FitJSON, waited: float) -> str:
        running = self.list_fits(state="running", limit=1)
        if running:
            return (
                f"the fit {fit['id']} has been queued for {waited:.0f} s: the workers are busy"
                f" (with {running[0]['id']} and maybe more)"
            )
        return (
            f"the fit {fit['id']} has been queued for {waited:.0f} s and no fit of yours runs: no worker"
            " seems to be taking fits (start one with `rlqr worker`, or `rlqr serve --with-worker`)"
        )

    # -- batches ----------------------------------------------------------------------------

    def create_batch(
        self,
        *,
        fits: Sequence[Mapping[str, Any]] | None = None,
        spec: Mapping[str, Any] | None = None,
        sweep: Mapping[str, Sequence[Any]] | None = None,
        name: str | None = None,
        tags: Sequence[str] | None = None,
        notes: str | None = None,
        idempotency_key: str | None = None,
    ) -> BatchCreatedJSON:
        """Queues many fits at once: explicit `fits` (specs), or one `spec` and a `sweep`
        ({field: [values]}, dotted fields like "optimizer.lr") whose cartesian product gives them."""
        body = {
            "fits": jsonable(fits) if fits is not None else None,
            "spec": jsonable(spec) if spec is not None else None,
            "sweep": jsonable(sweep) if sweep is not None else None,
            "name": name,
            "tags": list(tags) if tags is not None else None,
            "notes": notes,
        }
        return cast(
            BatchCreatedJSON,
            self._json(
                "POST",
                "/v1/batches",
                json={k: v for k, v in body.items() if v is not None},
                headers=self._idempotency(idempotency_key),
            ),
        )

    def list_batches(
        self, *, tags: Sequence[str] = (), sort: str | None = None, limit: int | None = 100
    ) -> list[BatchJSON]:
        """This tenant's batches; `tags`: with every one of them; `sort`: created_at or name,
        "-" first for descending."""
        return self._paged("/v1/batches", {"tag": list(tags), "sort": sort}, limit)

    def get_batch(self, batch_id: str) -> BatchDetailJSON:
        """The batch, its counts by state and its fits."""
        return cast(BatchDetailJSON, self._json("GET", f"/v1/batches/{batch_id}"))

    def batch_summary(self, batch_id: str, best_by: str | None = None) -> BatchSummaryJSON:
        """One row per fit: the swept values, K, final losses and costs, and the best fit by
        `best_by` (a metric; the service's default if None)."""
        params = {"format": "json"} | ({"best_by": best_by} if best_by else {})
        return cast(BatchSummaryJSON, self._json("GET", f"/v1/batches/{batch_id}/summary", params=params))

    def batch_summary_csv(self, batch_id: str, best_by: str | None = None) -> str:
        """The same summary as CSV text (one row per fit)."""
        params = {"format": "csv"} | ({"best_by": best_by} if best_by else {})
        return self._send("GET", f"/v1/batches/{batch_id}/summary", params=params).text

    def update_batch(
        self,
        batch_id: str,
        *,
        name: str | None = None,
        tags: Sequence[str] | None = None,
        notes: str | None = None,
    ) -> BatchJSON:
        """Sets the batch's name, tags (the whole list) or notes; what is None is left as it is."""
        body = {"name": name, "tags": list(tags) if tags is not None else None, "notes": notes}
        return cast(
            BatchJSON,
            self._json(
                "PATCH", f"/v1/batches/{batch_id}", json={k: v for k, v in body.items() if v is not None}
            ),
        )

    def cancel_batch(self, batch_id: str) -> BatchDetailJSON:
        """Cancels its queued fits at once, its running ones within an iteration."""
        return cast(BatchDetailJSON, self._json("POST", f"/v1/batches/{batch_id}/cancel"))

    def wait_batch(
        self, batch_id: str, progress: bool = True, timeout: float | None = None, poll_interval: float = 1.0
    ) -> BatchDetailJSON:
        """Until every fit of the batch has ended (a progress bar of the finished fits); returns
        the batch: its `counts` say how they ended. `WaitTimeout` after `timeout` seconds."""
        started, bar = time.monotonic(), None
        try:
            while True:
                batch = self.get_batch(batch_id)
                counts, total = batch["counts"], len(batch["fits"])
                ended = counts.get("succeeded", 0) + counts.get("failed", 0) + counts.get("cancelled", 0)
                if progress:
                    if bar is None:
                        bar = _new_bar(total, "fits", batch_id)
                    bar.n = ended
                    bar.set_postfix_str(" ".join(f"{k} {v}" for k, v in counts.items() if v), refresh=False)
                    bar.refresh()
                if ended >= total:
                    return batch
                waited = time.monotonic() - started
                if timeout is not None and waited >= timeout:
                    raise WaitTimeout(
                        f"the batch {batch_id} has {total - ended} fit(s) not ended after {waited:.0f} s"
                    )
                time.sleep(poll_interval)
        finally:
            if bar is not None:
                bar.close()

    # -- evaluations ------------------------------------------------------------------------

    def evaluate(
        self,
        K: MatrixLike | None = None,
        *,
        fit_id: str | None = None,
        A: MatrixLike | None = None,
        B: MatrixLike | None = None,
        A_bar: MatrixLike | None = None,
        B_bar: MatrixLike | None = None,
        D: MatrixLike | None = None,
        Q: MatrixLike | None = None,
        R: MatrixLike | None = None,
        sigma: float | None = None,
    ) -> EvaluationJSON:
        """How a gain behaves on a system: one model (A, B), or a nominal model and its set
        (A_bar, B_bar, D) for the certified worst-case bound. With `fit_id`, what is not given
        (K, A_bar, B_bar, D, Q, R, sigma) is that fit's controller's. Stored: `list_evaluations`."""
        given = {"K": K, "A": A, "B": B, "A_bar": A_bar, "B_bar": B_bar, "D": D, "Q": Q, "R": R}
        body: dict[str, Any] = {k: _matrix(v, k) for k, v in given.items() if v is not None}
        if fit_id is not None:
            body["fit_id"] = fit_id
        if sigma is not None:
            body["sigma"] = float(sigma)
        return cast(EvaluationJSON, self._json("POST", "/v1/evaluations", json=body))

    def list_evaluations(self, fit_id: str | None = None, *, limit: int | None = 100) -> list[EvaluationJSON]:
        """The stored evaluations, of one fit if `fit_id`."""
        return self._paged("/v1/evaluations", {"fit_id": fit_id}, limit)

    def get_evaluation(self, evaluation_id: str) -> EvaluationJSON:
        return cast(EvaluationJSON, self._json("GET", f"/v1/evaluations/{evaluation_id}"))


def _new_bar(total: int, unit: str, description: str) -> Any:
    from tqdm.auto import tqdm

    return tqdm(total=max(total, 1), unit=unit, desc=description, dynamic_ncols=True, leave=True)


def _progress_bar(fit: FitJSON) -> Any:
    return _new_bar(fit["progress"]["total"], "it", fit["state"])
