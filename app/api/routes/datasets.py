"""Datasets: demonstrations stored once, fitted many times."""

from typing import Annotated

from fastapi import APIRouter, File, Form, Header, Query, UploadFile, status
from fastapi.concurrency import run_in_threadpool
from fastapi.encoders import jsonable_encoder
from fastapi.responses import JSONResponse
from sqlalchemy.orm import Session

from app.api import idempotency, pagination
from app.api.deps import CallerDep, SettingsDep
from app.api.responses import dataset_out
from app.models import Tenant
from app.schemas import LABEL, DatasetCreate, DatasetOut, Page, TrajectoryIn
from app.services import datasets, uploads

router = APIRouter(prefix="/v1/datasets", tags=["datasets"])


@router.post("", status_code=status.HTTP_201_CREATED, response_model=DatasetOut)
async def create_dataset(
    body: DatasetCreate,
    caller: CallerDep,
    settings: SettingsDep,
    idempotency_key: Annotated[str | None, Header(alias=idempotency.HEADER)] = None,
) -> JSONResponse:
    def create(session: Session, tenant: Tenant) -> tuple[int, DatasetOut, dict[str, str]]:
        dataset = datasets.store(session, tenant, body.name, body.trajectories, body.ground_truth, settings)
        return 201, dataset_out(dataset), {"Location": f"/v1/datasets/{dataset.id}"}

    digest = idempotency.request_digest("POST", "/v1/datasets", body)
    return await caller.run(idempotency.once(idempotency_key, digest, create), writes=True)


@router.post("/upload", status_code=status.HTTP_201_CREATED, response_model=DatasetOut)
async def upload_dataset(
    caller: CallerDep,
    settings: SettingsDep,
    name: Annotated[str, Form(min_length=1, max_length=200, pattern=LABEL, description="a name to show")],
    file: Annotated[UploadFile, File(description=".npz or .csv (see the formats in the docs)")],
) -> JSONResponse:
    """A dataset from a NumPy `.npz` or a CSV file: a multipart form with `name` and `file`,
    whose filename's extension decides the format.

    - `.npz` (`numpy.savez` or `savez_compressed`): either two arrays `states` (N, T+1, n) and
      `actions` (N, T, m), N trajectories of one length; or one pair per trajectory,
      `states_0`, `actions_0`, `states_1`, ... (lengths may differ, numbered from 0 without
      gaps). No other arrays; integers or floats, read as float64 (bool, complex, strings,
      dates and objects are refused). Each array's header is checked against the limits
      before its data is read.
    - `.csv` (UTF-8, a byte-order mark and CRLF allowed): the header
      `trajectory,step,x1..xn,u1..um`, one row per step t = 0..T of each trajectory, `step`
      counting 0, 1, 2, ... within it; the last row of a trajectory (step T) has empty action
      cells. A row out of order, repeated or missing is refused with its line.

    Every number must be finite; the limits are those of `POST /v1/datasets`. A refusal (422)
    names `file` or `name` and stores nothing."""
    content = await file.read()
    # Parsed before the write transaction starts: SQLite's write lock is not held meanwhile.
    trajectories = await run_in_threadpool(uploads.parse, file.filename or "", content, settings)

    def store(session: Session, tenant: Tenant) -> DatasetOut:
        dataset = datasets.store(session, tenant, name, trajectories, None, settings)
        session.commit()
        return dataset_out(dataset)

    created = await caller.run(store, writes=True)
    return JSONResponse(
        jsonable_encoder(created), status_code=201, headers={"Location": f"/v1/datasets/{created.id}"}
    )


@router.get("", response_model=Page[DatasetOut])
async def list_datasets(
    caller: CallerDep,
    settings: SettingsDep,
    page_size: int = Query(default=None, ge=1),
    page_token: str | None = None,
) -> Page[DatasetOut]:
    def page(session: Session, tenant: Tenant) -> Page[DatasetOut]:
        items, token = pagination.fetch(session, datasets.listing(tenant), page_size, page_token, settings)
        return Page[DatasetOut](items=[dataset_out(d) for d in items], next_page_token=token)

    return await caller.run(page)


@router.get("/{dataset_id}", response_model=DatasetOut)
async def get_dataset(dataset_id: str, caller: CallerDep) -> DatasetOut:
    return await caller.run(
        lambda session, tenant: dataset_out(datasets.owned_dataset(session, tenant, dataset_id))
    )


@router.get("/{dataset_id}/trajectories", response_model=Page[TrajectoryIn])
async def list_trajectories(
    dataset_id: str,
    caller: CallerDep,
    settings: SettingsDep,
    page_size: int = Query(default=None, ge=1),
    page_token: str | None = None,
) -> Page[TrajectoryIn]:
    def page(session: Session, tenant: Tenant) -> Page[TrajectoryIn]:
        query = datasets.trajectories_of(datasets.owned_dataset(session, tenant, dataset_id))
        items, token = pagination.fetch(session, query, page_size, page_token, settings)
        return Page[TrajectoryIn](
            items=[TrajectoryIn(states=t.states, actions=t.actions) for t in items], next_page_token=token
        )

    return await caller.run(page)


@router.delete("/{dataset_id}", status_code=status.HTTP_204_NO_CONTENT)
async def delete_dataset(dataset_id: str, caller: CallerDep) -> None:
    """Deletes the dataset, its trajectories and its finished fits with their controllers. Refused
    (409) while a fit on it is queued or running: cancel those first."""
    await caller.run(lambda session, tenant: datasets.remove(session, tenant, dataset_id), writes=True)
