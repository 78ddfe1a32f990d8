"""numba's on-disk cache of the compiled kernels: consistent with every source they read, and
usable from a read-only install.

Consistency. numba drops a function's cached machine code when that function's own source file
changes, not when a function it calls in another file does, nor when a module-level constant it
reads (which it freezes into the machine code) changes in the module that defines it. A kernel
compiled against an older callee or constant then runs with it (seen here: a segmentation fault
after one kernel module was edited; a Newton constant changed in `_newton.py` that the torch path
followed and the cached kernels did not). So the stamp beside the cache hashes the kernels'
sources and those of every project module they import from (`sources`), and where it differs
from the one recorded, every kernel's cached entries are dropped before any is loaded.

Where the cache lives (`install_locators`, before the kernel modules are imported): numba looks
for a writable `__pycache__` beside the source, then a user-wide directory. An install tree that
is read-only (a system package, a Docker image run as another user) holds a cache compiled at
install time that numba would ignore, compiling for minutes into $HOME instead, or failing to
import where $HOME is read-only too. So the kernels also take, in this order: numba's own
choices (`NUMBA_CACHE_DIR`, a writable `__pycache__`); a read-only `__pycache__` whose stamp says
it was compiled from these sources; the user-wide directory; and last a directory of the
process's own (compiled once per process, never an import error).

Without numba's JIT (`NUMBA_DISABLE_JIT=1`) nothing is compiled: `COMPILED` is False and the
layers use their reference paths (torch Newton, the SDP).
"""

import ast
import atexit
import contextlib
import fcntl
import functools
import hashlib
import importlib.util
import logging
import shutil
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import numba
from numba.core import caching
from numba.core.registry import CPUDispatcher

STAMP = "rlqr-kernels.sha256"
COMPILED = not numba.config.DISABLE_JIT
"""Whether the kernels are compiled (False under NUMBA_DISABLE_JIT: the reference paths serve)."""
PACKAGE = "robustlqr.layers"
KERNELS = (
    "_kernel_lapack",
    "_kernel_algebra",
    "_kernel_regular",
    "_kernel_singular",
    "_kernel_newton",
    "_kernel_fixed_gain",
)
log = logging.getLogger("robustlqr.kernels")


def _origin(module: str) -> Path | None:
    try:
        spec = importlib.util.find_spec(module)
    except (ImportError, ValueError):
        return None
    return Path(spec.origin) if spec is not None and spec.origin is not None else None


def sources(kernel_files: Iterable[Path], root: str) -> list[Path]:
    """The kernels' source files and those of every module of the package `root` they import
    from (a module's constants are frozen into the kernels that read them), sorted."""
    found: set[Path] = set()
    for file in kernel_files:
        found.add(file)
        for node in ast.walk(ast.parse(file.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                # A module imported from a package, or names from a module (its constants).
                names = [
                    f"{node.module}.{alias.name}" if _origin(f"{node.module}.{alias.name}") else node.module
                    for alias in node.names
                ]
            elif isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            else:
                continue
            for name in names:
                if name.split(".")[0] == root and (origin := _origin(name)) is not None:
                    found.add(origin)
    return sorted(found)


def digest(kernel_files: Iterable[Path], root: str) -> str:
    files = sources(kernel_files, root)
    return hashlib.sha256(b"".join(f.read_bytes() for f in files)).hexdigest()


def _kernel_files() -> list[Path]:
    spec = importlib.util.find_spec(PACKAGE)
    assert spec is not None and spec.submodule_search_locations is not None  # this package
    folder = Path(next(iter(spec.submodule_search_locations)))
    return [folder / f"{name}.py" for name in KERNELS]


class _ReadOnlyInTreeLocator(caching.InTreeCacheLocator):  # type: ignore[misc]  # numba is untyped
    """A kernel's `__pycache__` that cannot be written but holds a cache compiled from the
    kernels' current sources (its stamp says so): read, never written."""

    kernel_digest: str = ""

    def ensure_cache_path(self) -> None:
        stamp = Path(self.get_cache_path()) / STAMP
        if not stamp.is_file() or stamp.read_text() != self.kernel_digest:
            raise OSError(f"no cache of these kernels in {stamp.parent}")

    @classmethod
    def from_function(cls, py_func: Callable[..., Any], py_file: str) -> Any:
        if Path(py_file) not in _KERNEL_FILES:
            return None
        return super().from_function(py_func, py_file)


class _ProcessLocator(caching.UserProvidedCacheLocator):  # type: ignore[misc]  # numba is untyped
    """Last resort for the kernels: a directory of this process's own, removed at its exit."""

    @classmethod
    def from_function(cls, py_func: Callable[..., Any], py_file: str) -> Any:
        if Path(py_file) not in _KERNEL_FILES:
            return None
        self = cls.__new__(cls)
        self._py_file, self._lineno = py_file, py_func.__code__.co_firstlineno
        self._cache_path = str(_process_directory() / cls.get_suitable_cache_subpath(py_file))
        self.ensure_cache_path()
        return self


_KERNEL_FILES: set[Path] = set()


@functools.cache
def _process_directory() -> Path:
    """The process's own cache directory, made at its first use and removed at its exit."""
    folder = Path(tempfile.mkdtemp(prefix="rlqr-kernels-"))
    atexit.register(shutil.rmtree, folder, ignore_errors=True)
    log.warning(
        "no writable cache for the robust layer's kernels (install tree and user cache read-only):"
        " they compile in this process (minutes), into %s",
        folder,
    )
    return folder


def install_locators() -> None:
    """numba's cache locators with the two of this module's for the kernels (module docstring);
    the others' functions are cached as numba would."""
    if _KERNEL_FILES:
        return
    files = _kernel_files()
    _KERNEL_FILES.update(files)
    _ReadOnlyInTreeLocator.kernel_digest = digest(files, PACKAGE.split(".")[0])
    classes = list(caching.CacheImpl._locator_classes)
    user_wide = classes.index(caching.UserWideCacheLocator)
    classes.insert(user_wide, _ReadOnlyInTreeLocator)
    classes.append(_ProcessLocator)
    caching.CacheImpl._locator_classes = classes


def keep_consistent(modules: Iterable[ModuleType]) -> None:
    """Drop the cached entries of every compiled function in `modules` unless the cache was
    written from the current sources of the modules and of those they import from; then record
    them. A read-only cache (chosen only when its stamp matches) is never written: a kernel
    missing from it (another processor) compiles in memory."""
    modules = list(modules)
    dispatchers = [f for m in modules for f in vars(m).values() if isinstance(f, CPUDispatcher)]
    if not dispatchers:  # NUMBA_DISABLE_JIT: nothing compiled, nothing cached
        return
    read_only = [d for d in dispatchers if isinstance(d._cache._impl.locator, _ReadOnlyInTreeLocator)]
    for dispatcher in read_only:
        dispatcher._cache.save_overload = _no_save
    writable = [d for d in dispatchers if d not in read_only]
    current = digest((Path(str(m.__file__)) for m in modules), modules[0].__name__.split(".")[0])
    for folder in {Path(d._cache._cache_path) for d in writable}:
        stamp = folder / STAMP
        try:
            if stamp.read_text() == current:
                continue
        except OSError:
            pass  # no stamp yet: a cache from before, or none
        for dispatcher in writable:
            if Path(dispatcher._cache._cache_path) == folder:
                dispatcher._cache.flush()
        stamp.write_text(current)


def _no_save(signature: Any, data: Any) -> None:
    """A read-only cache keeps what it holds."""


LOCK = "rlqr-kernels.lock"
PROGRESS_SECONDS = 10.0


@contextlib.contextmanager
def compiling(entry: CPUDispatcher, progress: Callable[[str], None] | None) -> Iterator[None]:
    """Around the first calls of the kernels in a process (`compile_kernels`): one process at a
    time compiles into a cache directory (a lock file in it), so that workers started together on
    an empty cache compile once, not each (three took 400 s each and 1.7 GB between them), and
    the others load what it compiled. `progress` is told every PROGRESS_SECONDS while this
    waits or compiles (loading a cache takes about a second: it says nothing)."""
    started = time.monotonic()
    done = threading.Event()

    def tell() -> None:
        while not done.wait(PROGRESS_SECONDS):
            if progress is not None:
                progress(
                    "compiling the robust layer's kernels (once per install, about 4 minutes on 2 cores),"
                    f" or waiting for the process that does: {time.monotonic() - started:.0f} s"
                )

    ticker = threading.Thread(target=tell, daemon=True)
    ticker.start()
    try:
        locator = entry._cache._impl.locator
        if isinstance(locator, _ReadOnlyInTreeLocator):
            yield
            return
        with open(Path(entry._cache._cache_path) / LOCK, "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(lock, fcntl.LOCK_UN)
    finally:
        done.set()
        ticker.join()


install_locators()
kernel = numba.njit(cache=True)
"""The kernels' decorator: compiled by numba and cached, with this module's locators in place."""
