"""robustlqr: differentiable nominal and robust LQR layers, evaluation, and imitation learning.

A plain library (torch, cvxpy, cvxpylayers, numpy, scipy); it imports nothing from the service.
"""

import os

# MKL (torch's BLAS and LAPACK) computes a matrix's product or factorisation differently by the
# alignment of its memory, which a matrix's place in a batch sets: a fit's numbers in a group
# would differ from the same fit's alone in the last digits (and, through the best iterate's
# choice, more). Its strict reproducible mode makes them the same; it is read when MKL starts,
# so set before torch is imported (a process that imported torch first keeps its own setting).
os.environ.setdefault("MKL_CBWR", "AUTO,STRICT")

import torch  # noqa: E402  # after MKL's setting

F64 = torch.float64
"""The library computes in float64 throughout."""
