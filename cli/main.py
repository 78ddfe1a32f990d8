"""The `rlqr` command: the service, its workers, keys, and the paper's experiments."""

import argparse
import logging
import os
import sys
from collections.abc import Sequence
from pathlib import Path

from pydantic import ValidationError
from sqlalchemy import make_url

from app.core.config import Settings
from app.core.json_logs import configure as configure_logging
from app.core.processes import SERVE_PID_VARIABLE
from app.core.security import bootstrap, create_key, list_keys, revoke_key
from app.db import Database
from app.migrate import upgrade
from cli.commands import add_commands as add_api_commands

DEFAULT_KEY_FILE = Path("rlqr-default.key")
GRACEFUL_SHUTDOWN_SECONDS = 30  # requests in flight at SIGTERM get this long to finish
# A worker at SIGTERM stops its fit within one iteration and gives it back to the queue; the
# largest fits' iterations take seconds, a database that is busy a few more.
WORKER_GRACEFUL_SECONDS = 30


def _settings(args: argparse.Namespace) -> Settings:
    """The settings from the environment and the options; an invalid one said in a line that
    names its variable, not a traceback."""
    overrides = {"database_url": args.database_url} if getattr(args, "database_url", None) else {}
    try:
        return Settings(**overrides)
    except ValidationError as invalid:
        for error in invalid.errors():
            if error["loc"]:
                variable = f"RLQR_{str(error['loc'][0]).upper()}"
                print(
                    f"rlqr: invalid setting {variable}: {error['msg']} (got {error['input']!r})",
                    file=sys.stderr,
                )
            else:  # settings that disagree with each other
                print(
                    f"rlqr: invalid settings: {error['msg'].removeprefix('Value error, ')}", file=sys.stderr
                )
        raise SystemExit(2) from None


def _migrated_database(settings: Settings) -> Database:
    """The settings' database, brought to the newest schema first."""
    upgrade(settings.database_url)
    return Database.from_settings(settings)


def serve(args: argparse.Namespace) -> None:
    import uvicorn

    from cli.http_protocol import GuardedH11Protocol, connection_limits

    configure_logging()
    settings = _settings(args)
    os.environ["RLQR_DATABASE_URL"] = settings.database_url  # for the API processes
    database = _migrated_database(settings)
    with database.session() as session:
        written = bootstrap(session, args.key_file)
    if written:
        print(
            f"created tenant 'default'; its API key is in {written.resolve()} (readable by you only)",
            flush=True,
        )
    database.engine.dispose()  # the API processes and the worker open their own
    if args.with_worker:
        sys.exit(_serve_with_worker(args))
    limits = connection_limits()
    logging.getLogger("rlqr.serve").info(
        "limits per API process: %d connections, 503 past %d in flight, request heads within %g s"
        " and %d bytes",
        limits.max_connections,
        settings.http_limit_concurrency,
        limits.header_timeout_seconds,
        settings.http_max_header_bytes,
    )
    if args.processes > 1:
        os.environ[SERVE_PID_VARIABLE] = str(os.getpid())
    # Our JSON-lines logging, uvicorn's own access log off (RequestLog writes one line per request).
    uvicorn.run(
        "app.main:served_app",
        factory=True,
        workers=args.processes,
        host=args.host,
        port=args.port,
        log_config=None,
        access_log=False,
        timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_SECONDS,
        http=GuardedH11Protocol,
        limit_concurrency=settings.http_limit_concurrency,
        timeout_keep_alive=settings.http_keep_alive_seconds,
        h11_max_incomplete_event_size=settings.http_max_header_bytes,
        backlog=settings.http_backlog,
    )


def _serve_with_worker(args: argparse.Namespace) -> int:
    """The API (this command without --with-worker) and a worker as supervised child processes."""
    from cli.supervisor import Child, Supervisor

    command = [sys.executable, "-m", "cli"]
    api = Child(
        "API",
        [
            *command,
            "serve",
            "--host",
            args.host,
            "--port",
            str(args.port),
            "--processes",
            str(args.processes),
            "--key-file",
            str(args.key_file),
        ],
        graceful_seconds=GRACEFUL_SHUTDOWN_SECONDS + 5,  # uvicorn's drain, then its own shutdown
    )
    worker = Child("worker", [*command, "worker"], graceful_seconds=WORKER_GRACEFUL_SECONDS)
    return Supervisor(api, worker, dict(os.environ)).run()


def worker(args: argparse.Namespace) -> None:
    import torch

    from worker.main import run_worker

    configure_logging()
    settings = _settings(args)
    os.nice(settings.worker_niceness)
    torch.set_num_threads(settings.worker_threads)
    upgrade(settings.database_url)
    run_worker(settings, once=args.once)


def copy_database(args: argparse.Namespace) -> None:
    from app.database_copy import TargetNotEmptyError
    from app.database_copy import copy_database as copy

    source = _settings(args).database_url
    try:
        counts = copy(source, args.to)
    except TargetNotEmptyError as error:
        sys.exit(f"rlqr: {error}; copy into an empty database")
    for table, count in counts.items():
        print(f"{table}: {count} rows")
    print(f"copied {source.split('@')[-1]} into {args.to.split('@')[-1]}")


def keys_create(args: argparse.Namespace) -> None:
    settings = _settings(args)
    with _migrated_database(settings).session() as session:
        print(create_key(session, args.tenant))


def _existing_database(settings: Settings) -> Settings:
    """The settings, once their database is known to exist: an SQLite file that does not is
    refused (opening it would create an empty database there)."""
    url = make_url(settings.database_url)
    if url.get_backend_name() == "sqlite" and url.database not in (None, "", ":memory:"):
        if not Path(url.database).exists():
            sys.exit(
                f"rlqr: no database at {Path(url.database).resolve()}"
                " (give --database-url or RLQR_DATABASE_URL, or run where rlqr serve runs)"
            )
    return settings


def keys_list(args: argparse.Namespace) -> None:
    settings = _existing_database(_settings(args))
    with _migrated_database(settings).session() as session:
        for tenant, prefix, created, revoked in list_keys(session):
            print(
                f"{tenant}\t{prefix}...\tcreated {created}\t{'revoked ' + revoked if revoked else 'active'}"
            )


def keys_revoke(args: argparse.Namespace) -> None:
    settings = _existing_database(_settings(args))
    with _migrated_database(settings).session() as session:
        try:
            revoke_key(session, args.prefix)
        except ValueError as error:
            sys.exit(str(error))
    print(f"revoked the key {args.prefix}...")


def openapi(args: argparse.Namespace) -> None:
    from app.main import openapi_yaml

    print(openapi_yaml(), end="")


def experiment(args: argparse.Namespace) -> None:
    from robustlqr.experiments import adp, low_data, systems, table1, table2

    experiments = {"table1": table1, "table2": table2, "adp": adp, "systems": systems, "low-data": low_data}
    experiments[args.name].main(args.options)


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="rlqr", description="Learn robust linear controllers from demonstrations."
    )
    parser.add_argument("--database-url", help="SQLAlchemy URL (default: $RLQR_DATABASE_URL or ./rlqr.db)")
    commands = parser.add_subparsers(dest="command", required=True)

    p = commands.add_parser("serve", help="run the API (and, with --with-worker, a worker)")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--with-worker", action="store_true")
    p.add_argument(
        "--processes", type=int, default=1, help="API processes sharing the port (uvicorn's workers)"
    )
    p.add_argument(
        "--key-file", type=Path, default=DEFAULT_KEY_FILE, help="where the first tenant's key goes"
    )
    p.set_defaults(run=serve)

    p = commands.add_parser("worker", help="claim and run queued fits")
    p.add_argument("--once", action="store_true", help="stop when the queue is empty")
    p.set_defaults(run=worker)

    p = commands.add_parser(
        "copy-database",
        help="copy every row of this database (--database-url) into another, empty one, e.g. PostgreSQL",
    )
    p.add_argument("--to", required=True, help="the target's SQLAlchemy URL, e.g. postgresql+psycopg://...")
    p.set_defaults(run=copy_database)

    p = commands.add_parser("keys", help="API keys")
    keys = p.add_subparsers(dest="keys_command", required=True)
    k = keys.add_parser("create", help="print a new key for a tenant (created if new)")
    k.add_argument("--tenant", required=True)
    k.set_defaults(run=keys_create)
    k = keys.add_parser("list", help="every key's tenant and prefix (never the key)")
    k.set_defaults(run=keys_list)
    k = keys.add_parser("revoke", help="revoke the key with this prefix (refused at once afterwards)")
    k.add_argument("prefix")
    k.set_defaults(run=keys_revoke)

    add_api_commands(commands)  # demo, fit, batch, dataset: cli/commands.py

    p = commands.add_parser("openapi", help="print the OpenAPI document (YAML)")
    p.set_defaults(run=openapi)

    p = commands.add_parser("experiment", help="run one of the paper's experiments")
    p.add_argument("name", choices=["table1", "table2", "adp", "systems", "low-data"])
    p.add_argument("options", nargs=argparse.REMAINDER, help="options of the experiment (see --help)")
    p.set_defaults(run=experiment)

    args = parser.parse_args(argv)
    try:
        args.run(args)
    except BrokenPipeError:
        # The reader stopped reading (`rlqr fit list | head -1`): not an error of ours. Python
        # would flush stdout again at exit and fail there too, so it goes to /dev/null first.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        raise SystemExit(0) from None
