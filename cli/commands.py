"""The `rlqr` client commands (`demo`, `fit ...`, `batch ...`, `dataset ...`), on `rlqr_client`.

Each talks to a running service (`--url`, default `RLQR_URL` or http://127.0.0.1:8000) with the
key `rlqr_client.resolve_key` finds (`--key`, `--key-file`, `RLQR_KEY`, `RLQR_KEY_FILE`, the
user's config directory, `./rlqr-default.key`). Errors are one line on stderr, `rlqr: ...`,
never a traceback, and the exit status says what happened (EXIT_STATUSES)."""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

from app.metrics import Metric
from rlqr_client import (
    Client,
    FitEnded,
    RlqrError,
    WaitTimeout,
    default_url,
)
from rlqr_client.client import EXPORT_FORMATS
from rlqr_client.models import ControllerJSON, FitJSON, WarningJSON

EXIT_ERROR, EXIT_FIT_ENDED, EXIT_TIMEOUT = 1, 3, 4
EXIT_STATUSES = (
    "exit status: 0 done; 1 an error (the service's answer, no connection, no key); 2 bad usage;"
    " 3 the fit failed or was cancelled; 4 --timeout passed (no worker took the fit, or it still runs)"
)
WARN_AFTER_SECONDS = 30.0
DEMO_ACTION_NOISE = 0.1
DEMO_TIMEOUT_SECONDS = 900.0  # the demo's fit takes well under a minute on one worker
Command = Callable[[argparse.Namespace, Client], None]


def format_matrix(rows: Sequence[Sequence[float]], indent: str = "  ") -> str:
    """A matrix as aligned rows of numbers (6 significant digits), one line per row."""
    cells = [[f"{value:.6g}" for value in row] for row in rows]
    widths = [max(len(row[j]) for row in cells) for j in range(max(map(len, cells), default=0))]
    return "\n".join(
        indent + "  ".join(c.rjust(w) for c, w in zip(row, widths, strict=False)) for row in cells
    )


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    widths = [max(len(str(cell)) for cell in column) for column in zip(header, *rows, strict=True)]
    return "\n".join(
        "  ".join(str(cell).ljust(width) for cell, width in zip(line, widths, strict=True)).rstrip()
        for line in [header, *rows]
    )


def _number(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value) if not isinstance(value, list | dict) else json.dumps(value)


def _time(iso: str) -> str:
    """An ISO 8601 time as `YYYY-MM-DD HH:MM:SS` (UTC, as the service sends it)."""
    return iso[:19].replace("T", " ")


def _stderr(line: str) -> None:
    from tqdm.auto import tqdm

    tqdm.write(line, file=sys.stderr)  # above a progress bar, if one is drawn


def _show_warning(message: Warning | str, *_: object, **__: object) -> None:
    _stderr(f"rlqr: warning: {message}")


def run(command: Command) -> Callable[[argparse.Namespace], None]:
    """`command(args, client)` with a client of the service, its errors turned into one line on
    stderr and an exit status."""

    def wrapped(args: argparse.Namespace) -> None:
        try:
            with warnings.catch_warnings():
                warnings.showwarning = _show_warning
                with Client(args.url, args.key, key_file=args.key_file) as client:
                    command(args, client)
        except FitEnded as error:
            _exit(EXIT_FIT_ENDED, str(error))
        except WaitTimeout as error:
            _exit(EXIT_TIMEOUT, str(error))
        except RlqrError as error:
            _exit(EXIT_ERROR, str(error))
        except KeyboardInterrupt:
            _exit(130, "interrupted")

    return wrapped


def _exit(status: int, message: str) -> NoReturn:
    print(f"rlqr: {message}", file=sys.stderr, flush=True)
    sys.exit(status)


def _wait(args: argparse.Namespace, client: Client, fit_id: str) -> FitJSON:
    """The fit followed to its end; a succeeded one's warnings printed."""
    fit = client.wait(fit_id, timeout=args.timeout, no_worker_warning_after=args.warn_after)
    controller = client.controller(fit_id)
    for warning in controller["warnings"]:
        _stderr(_warning_line(warning))
    recommendation = _recommendation(controller)
    if recommendation:
        _stderr(recommendation)
    return fit


# -- commands -----------------------------------------------------------------------------------


def demo(args: argparse.Namespace, client: Client) -> None:
    """A synthetic robust expert, its demonstrations posted, a robust fit of D, K beside K*."""
    system, trajectories, spec = demo_fit(args.seed, args.iterations)
    dataset = client.create_dataset(
        f"demo expert (seed {args.seed})",
        [(t.states, t.actions) for t in trajectories],
        ground_truth=system.as_dict(),
    )
    print(f"dataset {dataset['id']}: {dataset['trajectory_count']} demonstrations of the expert")
    fit = client.submit(dataset["id"], name=f"demo (seed {args.seed})", tags=["demo"], **spec)
    print(f"fit {fit['id']} queued")
    _wait(args, client, fit["id"])
    controller = client.controller(fit["id"])
    import torch

    K, expert = torch.tensor(controller["K"], dtype=torch.float64), system.K
    assert expert is not None  # synthetic_expert gives the expert's gain
    print(f"learned K:\n{format_matrix(controller['K'])}\nexpert's K*:\n{format_matrix(expert.tolist())}")
    print(f"relative error |K - K*| / |K*| = {float((K - expert).norm() / expert.norm()):.4f}")
    print(f"certified worst-case cost {_number(controller['worst_case_cost'])}")
    print(f"validation cost {_number(controller['validation_cost'])}")
    recommendation = _recommendation(controller)
    if recommendation:
        print(recommendation)
    for warning in controller["warnings"]:
        print(_warning_line(warning))


def demo_fit(seed: int, iterations: int) -> tuple[Any, list[Any], dict[str, Any]]:
    """The demo's expert, its demonstrations and the fit's spec: the paper's S1 setting (the
    model known, a diagonal D learned from 50 I). The expert acts with a spread of its own
    (DEMO_ACTION_NOISE): one that acts exactly is imitated exactly by least squares, and the
    fit would end recommending that instead, with warnings."""
    import torch

    from robustlqr.imitation import demonstrations, synthetic_expert

    system = synthetic_expert(3, 3, seed=seed)
    trajectories = demonstrations(
        system, 64, 20, torch.Generator().manual_seed(seed), action_noise=DEMO_ACTION_NOISE
    )
    known = {k: v for k, v in system.as_dict().items() if k in ("A_bar", "B_bar", "sigma", "Q", "R")}
    spec = {
        "layer": "robust",
        "learn": ["D"],
        "known": known,
        "init": {"D": (50.0 * torch.eye(system.D.shape[0], dtype=torch.float64)).tolist()},
        "D_structure": "diagonal",
        "loss": "action",
        "iterations": iterations,
        "optimizer": {"name": "rmsprop", "lr": 0.05},
    }
    return system, trajectories, spec


def fit_submit(args: argparse.Namespace, client: Client) -> None:
    try:
        spec = json.loads(args.spec.read_text())
    except (OSError, ValueError) as error:
        _exit(EXIT_ERROR, f"cannot read the spec {args.spec}: {getattr(error, 'strerror', None) or error}")
    fit = client.submit(spec=spec, name=args.name, tags=args.tag or None, notes=args.notes)
    print(fit["id"], flush=True)
    if args.watch:
        _wait(args, client, fit["id"])


def fit_watch(args: argparse.Namespace, client: Client) -> None:
    print(_wait(args, client, args.fit_id)["state"])


def fit_show(args: argparse.Namespace, client: Client) -> None:
    fit = client.get_fit(args.fit_id)
    print(json.dumps(fit, indent=1))
    if fit["state"] == "succeeded":
        recommendation = _recommendation(client.controller(args.fit_id))
        if recommendation:
            _stderr(recommendation)


def fit_list(args: argparse.Namespace, client: Client) -> None:
    found = client.list_fits(
        state=args.state,
        layer=args.layer,
        dataset_id=args.dataset,
        batch_id=args.batch,
        tags=args.tag,
        filters=args.filter,
        sort=args.sort,
        limit=args.limit,
    )
    if args.json:
        print(json.dumps(found, indent=1))
        return
    header = ("id", "state", "progress", "layer", "name", "tags", "created")
    rows = [
        (
            f["id"],
            f["state"],
            f"{f['progress']['iteration']}/{f['progress']['total']}",
            f["layer"],
            f.get("name") or "",
            ",".join(f.get("tags", [])),
            _time(f["created_at"]),
        )
        for f in found
    ]
    print(_table(header, rows) if rows else "no fits")


def _describe(controller: ControllerJSON) -> str:
    rows, columns = len(controller["K"]), len(controller["K"][0]) if controller["K"] else 0
    partial = ", partial: the last iteration of a cancelled fit" if controller.get("partial") else ""
    return f"K ({rows} x {columns}, u = K x{partial}):"


def fit_gain(args: argparse.Namespace, client: Client) -> None:
    """The gain to deploy on stdout, the recommended candidate's unless `--candidate` names
    another (`learned`: the fit's own); what it is and the warnings on stderr."""
    controller = client.controller(args.fit_id)
    if args.json:
        print(json.dumps(controller, indent=1))
        return
    robustness = controller.get("robustness")
    recommended = robustness["recommended"] if robustness else "learned"
    name = recommended if args.candidate == "recommended" else args.candidate
    if name == "learned":
        K = controller["K"]
    else:
        candidates = {c["name"]: c for c in robustness["candidates"]} if robustness else {}
        if name not in candidates:
            _exit(
                EXIT_ERROR,
                f"the fit has no candidate {name!r} (it has: {', '.join(['learned', *candidates])})",
            )
        gain = candidates[name]["K"]
        if gain is None:
            _exit(EXIT_ERROR, f"the candidate {name!r} has no gain: {candidates[name].get('note') or 'none'}")
        K = gain
    print(_describe(controller), file=sys.stderr)
    for warning in controller["warnings"]:
        print(_warning_line(warning), file=sys.stderr)
    recommendation = _recommendation(controller)
    if recommendation:
        print(recommendation, file=sys.stderr)
    print(f"printed: the {name} gain" + (" (recommended)" if name == recommended else ""), file=sys.stderr)
    print(format_matrix(K, indent=""))


def _warning_line(warning: WarningJSON | str) -> str:
    """A warning as a line; a server from before warning codes sends the message alone."""
    if isinstance(warning, str):
        return f"warning: {warning}"
    return f"warning [{warning['code']}]: {warning['message']}"


def _recommendation(controller: ControllerJSON) -> str | None:
    """Which candidate gain to deploy and why, with its K when it is not the learned one."""
    robustness = controller.get("robustness")
    if not robustness:
        return None
    name, reason = robustness["recommended"], robustness["recommendation_reason"]
    if name == "learned":
        return f"recommended: the learned gain ({reason})"
    chosen = next(c for c in robustness["candidates"] if c["name"] == name)
    return f"recommended instead: {name} ({reason}):\n" + format_matrix(chosen["K"] or [], indent="  ")


def fit_export(args: argparse.Namespace, client: Client) -> None:
    try:
        path = client.export_controller(args.fit_id, args.output, args.format)
    except ValueError as error:
        _exit(EXIT_ERROR, str(error))
    except OSError as error:
        _exit(EXIT_ERROR, f"cannot write {args.output}: {error.strerror or error}")
    print(f"wrote {path} ({args.format or path.suffix.lstrip('.')})")


def fit_tag(args: argparse.Namespace, client: Client) -> None:
    tags = None
    if args.tag or args.untag:
        current = set(client.get_fit(args.fit_id)["tags"])
        tags = sorted((current | set(args.tag)) - set(args.untag))
    if args.name is None and tags is None and args.notes is None:
        _exit(EXIT_ERROR, "nothing to change: give --name, --tag, --untag or --notes")
    fit = client.update_fit(args.fit_id, name=args.name, tags=tags, notes=args.notes)
    print(f"{fit['id']}\tname {fit['name'] or '-'}\ttags {','.join(fit['tags']) or '-'}")


def fit_cancel(args: argparse.Namespace, client: Client) -> None:
    print(client.cancel_fit(args.fit_id)["state"])


def batch_list(args: argparse.Namespace, client: Client) -> None:
    found = client.list_batches(tags=args.tag, sort=args.sort, limit=args.limit)
    if args.json:
        print(json.dumps(found, indent=1))
        return
    header = ("id", "fits", "succeeded", "failed", "running", "queued", "name", "tags", "created")
    rows = [
        (
            b["id"],
            str(b["fit_count"]),
            *(str(b["counts"][state]) for state in ("succeeded", "failed", "running", "queued")),
            b.get("name") or "",
            ",".join(b.get("tags", [])),
            _time(b["created_at"]),
        )
        for b in found
    ]
    print(_table(header, rows) if rows else "no batches")


# The summary table's heading of each metric: its name, "seconds" for the duration (narrower).
SUMMARY_HEADINGS = {
    metric: "seconds" if metric is Metric.DURATION_SECONDS else metric.value for metric in Metric
}


def batch_summary(args: argparse.Namespace, client: Client) -> None:
    if args.csv:
        print(client.batch_summary_csv(args.batch_id, args.best_by), end="")
        return
    summary = client.batch_summary(args.batch_id, args.best_by)
    if args.json:
        print(json.dumps(summary, indent=1))
        return
    header = ("", "fit", "state", *summary["swept"], *SUMMARY_HEADINGS.values())
    rows = [
        (
            "*" if row["fit_id"] == summary["best_fit_id"] else "",
            row["fit_id"],
            row["state"],
            *(_number(row["values"].get(field)) for field in summary["swept"]),
            *(_number(row.get(metric)) for metric in SUMMARY_HEADINGS),
        )
        for row in summary["rows"]
    ]
    print(_table(header, rows))
    best = summary["best_fit_id"]
    print(f"best by {summary['best_by']}: {best or 'none yet'}" + (" (*)" if best else ""))


def dataset_upload(args: argparse.Namespace, client: Client) -> None:
    try:
        dataset = client.upload_dataset(args.file, args.name)
    except OSError as error:
        _exit(EXIT_ERROR, f"cannot read {args.file}: {error.strerror or error}")
    print(dataset["id"])


def dataset_list(args: argparse.Namespace, client: Client) -> None:
    found = client.list_datasets(limit=args.limit)
    if args.json:
        print(json.dumps(found, indent=1))
        return
    header = ("id", "n", "m", "trajectories", "name", "created")
    rows = [
        (d["id"], str(d["n"]), str(d["m"]), str(d["trajectory_count"]), d["name"], _time(d["created_at"]))
        for d in found
    ]
    print(_table(header, rows) if rows else "no datasets")


# -- the parser ---------------------------------------------------------------------------------


def _connection_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--url", default=default_url(), help="the service (default: $RLQR_URL or %(default)s)")
    p.add_argument("--key", help="API key (default: --key-file, $RLQR_KEY, $RLQR_KEY_FILE, the config file)")
    p.add_argument("--key-file", type=Path, help="a file holding the API key")


def _wait_options(p: argparse.ArgumentParser, timeout: float | None = None) -> None:
    p.add_argument(
        "--timeout",
        type=float,
        default=timeout,
        help="give up waiting after this many seconds, exit status 4"
        + (" (default %(default)g)" if timeout else ""),
    )
    p.add_argument(
        "--warn-after",
        type=float,
        default=WARN_AFTER_SECONDS,
        help="warn when the fit is still queued after this many seconds (default %(default)g)",
    )


def _listing_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--limit", type=int, default=50, help="at most this many (default %(default)s)")
    p.add_argument("--json", action="store_true", help="the JSON, not a table")


def add_commands(commands: Any) -> None:
    """The client commands, added to the `rlqr` parser's subcommands (`commands`)."""

    def client_command(group: Any, name: str, command: Command, help: str) -> argparse.ArgumentParser:
        p: argparse.ArgumentParser = group.add_parser(name, help=help, description=help, epilog=EXIT_STATUSES)
        _connection_options(p)
        p.set_defaults(run=run(command))
        return p

    p = client_command(commands, "demo", demo, "fit a synthetic robust expert through the running API")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--iterations", type=int, default=40)
    _wait_options(p, DEMO_TIMEOUT_SECONDS)

    group = commands.add_parser("fit", help="client: submit, follow, list, label and export fits")
    fits = group.add_subparsers(dest="fit_command", required=True)
    f = client_command(fits, "submit", fit_submit, "queue a fit from a JSON spec file; prints its id")
    f.add_argument("spec", type=Path, help="a JSON file with the fit spec (with dataset_id)")
    f.add_argument("--name")
    f.add_argument("--tag", action="append", default=[], help="a tag (repeatable)")
    f.add_argument("--notes")
    f.add_argument("--watch", action="store_true", help="then follow it to its end, like `fit watch`")
    _wait_options(f)
    f = client_command(
        fits, "watch", fit_watch, "follow a fit to its end with a progress bar; prints its state"
    )
    f.add_argument("fit_id")
    _wait_options(f)
    f = client_command(fits, "show", fit_show, "print a fit (JSON)")
    f.add_argument("fit_id")
    f = client_command(fits, "list", fit_list, "list fits, filtered and sorted")
    f.add_argument("--state", choices=["queued", "running", "succeeded", "failed", "cancelled"])
    f.add_argument("--layer", choices=["robust", "lmi", "dare", "finite_horizon"])
    f.add_argument("--dataset", help="a dataset id")
    f.add_argument("--batch", help="a batch id")
    f.add_argument("--tag", action="append", default=[], help="with this tag (repeatable: all of them)")
    f.add_argument(
        "--filter",
        action="append",
        default=[],
        metavar="'FIELD OP VALUE'",
        help="e.g. 'validation_loss < 0.1' or 'spec.optimizer.lr = 0.05' (repeatable: all of them)",
    )
    f.add_argument(
        "--sort",
        default="-created_at",
        help="created_at, name, state, a metric or spec.<path>; --sort=-FIELD: descending"
        " (default: newest first)",
    )
    _listing_options(f)
    f = client_command(
        fits,
        "gain",
        fit_gain,
        "print the gain to deploy, the recommended one, as a matrix (--json: the controller)",
    )
    f.add_argument("fit_id")
    f.add_argument(
        "--candidate",
        default="recommended",
        help="which gain: recommended (default), learned (the fit's own), or another candidate's name",
    )
    f.add_argument("--json", action="store_true", help="the whole controller as JSON")
    f = client_command(fits, "export", fit_export, "write the controller to a file (.npz, .mat, .json)")
    f.add_argument("fit_id")
    f.add_argument("-o", "--output", type=Path, required=True, help="the file to write")
    f.add_argument("--format", choices=EXPORT_FORMATS, help="default: from the file's suffix")
    f = client_command(fits, "tag", fit_tag, "set a fit's name or notes, add or remove tags")
    f.add_argument("fit_id")
    f.add_argument("--name")
    f.add_argument("--tag", action="append", default=[], help="add this tag (repeatable)")
    f.add_argument("--untag", action="append", default=[], help="remove this tag (repeatable)")
    f.add_argument("--notes")
    f = client_command(fits, "cancel", fit_cancel, "cancel a queued or running fit")
    f.add_argument("fit_id")

    group = commands.add_parser("batch", help="client: list batches, compare a batch's fits")
    batches = group.add_subparsers(dest="batch_command", required=True)
    b = client_command(batches, "list", batch_list, "list batches with their fits' states")
    b.add_argument("--tag", action="append", default=[], help="with this tag (repeatable: all of them)")
    b.add_argument(
        "--sort",
        choices=["created_at", "-created_at", "name", "-name"],
        default="-created_at",
        help="default: newest first",
    )
    _listing_options(b)
    b = client_command(
        batches, "summary", batch_summary, "one row per fit: swept values, losses, costs, the best fit (*)"
    )
    b.add_argument("batch_id")
    b.add_argument("--best-by", help="the metric the best fit has lowest (default: the service's)")
    shape = b.add_mutually_exclusive_group()
    shape.add_argument("--csv", action="store_true", help="the service's CSV")
    shape.add_argument("--json", action="store_true", help="the JSON")

    group = commands.add_parser("dataset", help="client: upload and list datasets")
    sets = group.add_subparsers(dest="dataset_command", required=True)
    d = client_command(sets, "upload", dataset_upload, "upload a .npz or .csv file; prints the dataset's id")
    d.add_argument("file", type=Path)
    d.add_argument("--name", help="default: the file's name")
    d = client_command(sets, "list", dataset_list, "list datasets")
    _listing_options(d)
