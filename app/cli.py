"""The `rlqr` command: the service, its workers, keys, and the paper's experiments."""

import argparse
import logging
import os
import subprocess
import sys
from pathlib import Path

from app.core.config import Settings
from app.core.security import bootstrap, create_key
from app.db import Database
from app.migrate import upgrade

DEFAULT_KEY_FILE = Path("rlqr-default.key")


def _settings(args) -> Settings:
    overrides = {"database_url": args.database_url} if getattr(args, "database_url", None) else {}
    return Settings(**overrides)


def serve(args) -> None:
    import uvicorn

    from app.main import create_app

    settings = _settings(args)
    upgrade(settings.database_url)
    database = Database(settings.database_url)
    with database.session() as session:
        written = bootstrap(session, args.key_file)
    if written:
        print(
            f"created tenant 'default'; its API key is in {written.resolve()} (readable by you only)",
            flush=True,
        )
    worker = None
    if args.with_worker:
        environment = os.environ | {"RLQR_DATABASE_URL": settings.database_url}
        worker = subprocess.Popen([sys.executable, "-m", "app.cli", "worker"], env=environment)
    try:
        uvicorn.run(create_app(settings, database), host=args.host, port=args.port, log_level="info")
    finally:
        if worker is not None:
            worker.terminate()
            worker.wait(timeout=30)


def worker(args) -> None:
    from worker.main import run_worker

    settings = _settings(args)
    upgrade(settings.database_url)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    run_worker(settings, once=args.once)


def keys_create(args) -> None:
    settings = _settings(args)
    upgrade(settings.database_url)
    with Database(settings.database_url).session() as session:
        print(create_key(session, args.tenant))


def openapi(args) -> None:
    print(openapi_yaml(), end="")


def openapi_yaml() -> str:
    """The API's OpenAPI document as YAML (what openapi.yaml at the repository root holds)."""
    import yaml

    from app.main import create_app

    app = create_app(Settings(database_url="sqlite://"))
    return yaml.safe_dump(app.openapi(), sort_keys=False, allow_unicode=True)


def experiment(args) -> None:
    from robustlqr.experiments import adp, table1, table2

    {"table1": table1.main, "table2": table2.main, "adp": adp.main}[args.name](args.options)


def main(argv=None) -> None:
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
        "--key-file", type=Path, default=DEFAULT_KEY_FILE, help="where the first tenant's key goes"
    )
    p.set_defaults(run=serve)

    p = commands.add_parser("worker", help="claim and run queued fits")
    p.add_argument("--once", action="store_true", help="stop when the queue is empty")
    p.set_defaults(run=worker)

    p = commands.add_parser("keys", help="API keys")
    keys = p.add_subparsers(dest="keys_command", required=True)
    k = keys.add_parser("create", help="print a new key for a tenant (created if new)")
    k.add_argument("--tenant", required=True)
    k.set_defaults(run=keys_create)

    p = commands.add_parser("openapi", help="print the OpenAPI document (YAML)")
    p.set_defaults(run=openapi)

    p = commands.add_parser("experiment", help="run one of the paper's experiments")
    p.add_argument("name", choices=["table1", "table2", "adp"])
    p.add_argument("options", nargs=argparse.REMAINDER, help="options of the experiment (see --help)")
    p.set_defaults(run=experiment)

    args = parser.parse_args(argv)
    args.run(args)


if __name__ == "__main__":
    main()
