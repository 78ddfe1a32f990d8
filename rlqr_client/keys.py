"""Where the client finds its API key.

`resolve_key` looks, in this order, and takes the first it finds:

1. the `key` argument (`Client(url, key=...)`, `rlqr --key`);
2. the file given as `key_file` (`rlqr --key-file`);
3. the environment variable `RLQR_KEY`;
4. the file named by the environment variable `RLQR_KEY_FILE`, if set (it must exist);
5. the file `rlqr/key` in the user's configuration directory (platformdirs'
   `user_config_dir("rlqr")`: `~/.config/rlqr/key` on Linux, or under `$XDG_CONFIG_HOME`;
   `~/Library/Application Support/rlqr/key` on macOS; `%LOCALAPPDATA%\\rlqr\\key` on Windows);
6. `./rlqr-default.key`, the file `rlqr serve` writes in its working directory on first start.

A key file holds the key on its first line (surrounding whitespace ignored). Keep it readable by
you only (`chmod 600`).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

from platformdirs import user_config_dir

from rlqr_client.errors import KeyNotFound

KEY_ENVIRONMENT = "RLQR_KEY"
KEY_FILE_ENVIRONMENT = "RLQR_KEY_FILE"
DEFAULT_KEY_FILE = Path("rlqr-default.key")


def config_key_file() -> Path:
    """The key file in the user's configuration directory (step 5 of `resolve_key`)."""
    return Path(user_config_dir("rlqr")) / "key"


def _read(path: Path) -> str:
    try:
        key = path.read_text().strip()
    except OSError as error:
        raise KeyNotFound(f"cannot read the key file {path}: {error.strerror or error}") from None
    if not key:
        raise KeyNotFound(f"the key file {path} is empty")
    return key.splitlines()[0].strip()


def resolve_key(
    key: str | None = None,
    key_file: str | os.PathLike[str] | None = None,
    environ: Mapping[str, str] | None = None,
) -> str:
    """The API key, from the first of the places above that has one; `KeyNotFound` if none.

    A file named explicitly (`key_file`, `RLQR_KEY_FILE`) that cannot be read is an error, not
    skipped; the last two files are only looked at if they exist."""
    environ = os.environ if environ is None else environ
    if key:
        return key.strip()
    if key_file is not None:
        return _read(Path(key_file))
    if environ.get(KEY_ENVIRONMENT, "").strip():
        return environ[KEY_ENVIRONMENT].strip()
    if environ.get(KEY_FILE_ENVIRONMENT):
        return _read(Path(environ[KEY_FILE_ENVIRONMENT]))
    for candidate in (config_key_file(), DEFAULT_KEY_FILE):
        if candidate.is_file():
            return _read(candidate)
    raise KeyNotFound(
        f"no API key: pass one (--key), set {KEY_ENVIRONMENT} or {KEY_FILE_ENVIRONMENT}, or write it to"
        f" {config_key_file()} (also looked for ./{DEFAULT_KEY_FILE})"
    )
