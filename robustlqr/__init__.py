"""robustlqr: differentiable nominal and robust LQR layers, evaluation, and imitation learning.

A plain library (torch, cvxpy, cvxpylayers, numpy, scipy); it imports nothing from the service.
"""

import torch

F64 = torch.float64
"""The library computes in float64 throughout."""
