"""Settings, from the environment (RLQR_*) and defaults: one place for every knob."""

from functools import lru_cache

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="RLQR_")

    database_url: str = "sqlite:///./rlqr.db"
    database_busy_timeout_seconds: float = 5.0
    # Connections an API process keeps open. Requests past it open and close one each (a
    # quarter of the API's thread time at 10 clients when it was 5), up to 10 more; past that
    # they wait for one.
    database_pool_size: int = 20
    # PostgreSQL cancels a statement that runs longer (the API answers 503): no request's query
    # holds a backend for long, whether or not its client is still there.
    database_statement_timeout_seconds: float = Field(default=30.0, gt=0)
    # Limits on what one request may ask for.
    max_body_bytes: int = 20 * 1024 * 1024
    max_trajectories: int = 10_000
    max_trajectory_length: int = 10_000
    max_state_dim: int = 20
    max_action_dim: int = 20
    # Numbers in one dataset (states and actions), however it comes: a compressed .npz cannot
    # make the service hold more. A JSON or CSV body of max_body_bytes holds about 1 million at
    # full precision (20 bytes each), 1.9 million at 7 digits.
    max_dataset_values: int = 2_000_000
    max_batch_fits: int = 1_000
    # Per tenant: requests in a moving window (a `limits` rate string), fits queued or running.
    rate_limit: str = "100/second"
    max_active_fits_per_tenant: int = 10_000
    # Per tenant and API process: event streams open at once (each polls the database twice a
    # second), and evaluations queued or running (of `evaluation_queue` in all, so that one
    # tenant cannot take every place).
    max_streams_per_tenant: int = Field(default=20, ge=1)
    max_evaluations_per_tenant: int = Field(default=2, ge=1)
    queue_full_retry_after_seconds: int = 30
    page_size_default: int = 50
    page_size_max: int = 500
    # The queue: a running fit's lease, renewed by its worker's heartbeat (so it must outlast a
    # heartbeat's interval), runs out only when the worker is gone; a fit whose worker lives but
    # reports no progress for fit_stall_seconds is failed by the watchdog (its worker is stuck).
    lease_seconds: float = Field(default=30.0, gt=0)
    max_attempts: int = 3
    progress_interval_seconds: float = 1.0
    fit_stall_seconds: float = Field(default=900.0, gt=0)
    # Workers: below the API in CPU priority (on a shared machine the API's latency comes first),
    # one torch thread each (the layers' matrices are small; run more workers instead).
    worker_niceness: int = 10
    # A worker's heartbeat (from a thread of its own), and how recent one must be for /readyz
    # to count its worker as there.
    worker_heartbeat_seconds: float = Field(default=10.0, gt=0)
    worker_seen_within_seconds: float = Field(default=60.0, gt=0)
    # /readyz checks the database at most this often per API process, however many probes ask.
    readiness_cache_seconds: float = Field(default=1.0, ge=0)
    worker_threads: int = 1
    # The most fits of one batch a worker claims and trains side by side (docs/queue.md, "Groups"):
    # each adds its parameters, optimizer state and the layer's solution (kilobytes at these sizes)
    # and its outcome's work; 1 trains every fit alone.
    group_size: int = Field(default=16, ge=1, le=256)
    # Evaluations (POST /v1/evaluations), per API process: processes of their own at the
    # workers' priority (0: a thread of the API's, no process), and how many may be queued or
    # running before the next is refused (503). The processes are spawned: an app embedded in
    # a script needs the script's `if __name__ == "__main__":` guard, or 0 here.
    evaluation_processes: int = 1
    evaluation_queue: int = 8
    # `rlqr serve`'s HTTP server, per API process: its own guard against slow or piled-up
    # clients where no proxy stands in front (docs/reliability.md, "Connections").
    http_limit_concurrency: int = 1000  # connections or requests in flight past which: 503
    http_max_connections: int = 2000  # open connections past which new ones are closed at once
    http_header_timeout_seconds: float = 10.0  # a request head not whole by then: connection closed
    # A request body may take this long, and then as long as it has averaged the rate below.
    http_body_timeout_seconds: float = Field(default=10.0, gt=0)
    http_body_min_bytes_per_second: float = Field(default=500.0, gt=0)
    http_keep_alive_seconds: int = 5
    http_max_header_bytes: int = 16 * 1024  # a request head larger: 431
    http_backlog: int = 2048  # connections the kernel queues before the server accepts them

    @model_validator(mode="after")
    def _heartbeat_within_lease(self) -> "Settings":
        if self.worker_heartbeat_seconds >= self.lease_seconds:
            raise ValueError(
                f"RLQR_WORKER_HEARTBEAT_SECONDS ({self.worker_heartbeat_seconds:g}) must be less than"
                f" RLQR_LEASE_SECONDS ({self.lease_seconds:g}): the heartbeat renews the leases"
            )
        return self


@lru_cache
def get_settings() -> Settings:
    return Settings()
