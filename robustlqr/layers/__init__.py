"""Differentiable LQR layers. Sign convention everywhere: u = K x.

- `dare_lqr`: exact infinite-horizon LQR (Riccati, implicit gradients), the fast default.
- `lmi_lqr`: the paper's LMI-LQR layer, the same P from an SDP through cvxpylayers.
- `robust_lqr`: the paper's LMI-Robust-LQR layer (with the erratum's - lambda I term), solved
  exactly by Newton on its optimality conditions with a certificate, the SDP as fallback.
- `finite_horizon_lqr`: finite-horizon LQR as in differentiable MPC.

`compile_kernels` compiles the robust layer's Newton kernel (or loads it from numba's cache).
"""

from robustlqr.layers import (
    _kernel_algebra,
    _kernel_cache,
    _kernel_fixed_gain,
    _kernel_lapack,
    _kernel_newton,
    _kernel_regular,
    _kernel_singular,
)
from robustlqr.layers._robust_newton import compile_kernels
from robustlqr.layers.dare import LQRSolution, dare_lqr
from robustlqr.layers.finite_horizon import FiniteHorizonSolution, finite_horizon_lqr
from robustlqr.layers.robust import RobustLQRSolution, robust_lqr
from robustlqr.layers.sdp import lmi_lqr

_kernel_cache.keep_consistent(
    (_kernel_lapack, _kernel_algebra, _kernel_regular, _kernel_singular, _kernel_newton, _kernel_fixed_gain)
)

__all__ = [
    "FiniteHorizonSolution",
    "LQRSolution",
    "RobustLQRSolution",
    "compile_kernels",
    "dare_lqr",
    "finite_horizon_lqr",
    "lmi_lqr",
    "robust_lqr",
]
