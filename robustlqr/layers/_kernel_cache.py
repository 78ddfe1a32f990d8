"""numba's on-disk cache of the compiled kernels, kept consistent across their modules.

numba drops a function's cached machine code when that function's own source file changes, not
when a function it calls in another file does; a caller compiled against an older callee then
runs with it, and can crash the process (seen here: a segmentation fault after one kernel module
was edited). So the kernels' sources are hashed together, and where the hash differs from the
one recorded beside the cache, every kernel's cached entries are dropped before any is loaded.
"""

import hashlib
from collections.abc import Iterable
from pathlib import Path
from types import ModuleType

from numba.core.registry import CPUDispatcher

STAMP = "rlqr-kernels.sha256"


def keep_consistent(modules: Iterable[ModuleType]) -> None:
    """Drop the cached entries of every compiled function in `modules` unless the cache was
    written from the modules' current sources; then record them."""
    modules = list(modules)
    digest = hashlib.sha256(b"".join(Path(str(m.__file__)).read_bytes() for m in modules)).hexdigest()
    dispatchers = [f for m in modules for f in vars(m).values() if isinstance(f, CPUDispatcher)]
    stamp = Path(dispatchers[0]._cache._cache_path) / STAMP
    try:
        if stamp.read_text() == digest:
            return
    except OSError:
        pass  # no stamp yet: a cache from before, or none
    for dispatcher in dispatchers:
        dispatcher._cache.flush()
    try:
        stamp.write_text(digest)
    except OSError:
        pass  # a cache directory numba cannot write either: it compiles in memory each time
