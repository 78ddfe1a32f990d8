"""robustlqr: differentiable nominal and robust LQR layers, evaluation, and imitation learning.

A plain library (torch, cvxpy, cvxpylayers, numpy, scipy); it imports nothing from the service.
"""
