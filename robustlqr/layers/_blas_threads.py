"""One BLAS thread for the compiled kernels (`_kernel_*`).

Their LAPACK is SciPy's OpenBLAS (numba's bindings), which starts a thread per core: on a busy
2-core machine its second thread made the robust layer 7 times slower at n = 20, m = 10 (a
factorisation of 621 unknowns per Newton step), so the kernels run with one, as the layers run
torch (`robustlqr.imitation.fit`'s threads).
"""

import contextlib
import functools

import threadpoolctl


@functools.cache
def _thread_pools() -> threadpoolctl.ThreadpoolController:
    return threadpoolctl.ThreadpoolController()


def single_threaded() -> contextlib.AbstractContextManager[object]:
    """A context in which the BLAS libraries loaded (OpenBLAS of SciPy and NumPy) use one thread."""
    limit: contextlib.AbstractContextManager[object] = _thread_pools().limit(limits=1, user_api="blas")
    return limit
