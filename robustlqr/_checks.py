"""Input checks shared by the layers and the evaluation functions.

Each check either returns the input as a float64 tensor, ready to use, or raises one of the
typed errors in `robustlqr.errors` with the argument's name in the message. The conversions
are differentiable, so checked inputs keep their place in the autograd graph.
"""

import operator
from typing import SupportsIndex, SupportsInt, cast

import numpy as np
import numpy.typing as npt
import torch

from robustlqr.errors import NonFiniteError, NotPositiveDefiniteError, NotPositiveError, ShapeError

SYMMETRY_TOLERANCE = 1e-8

ArrayLike = torch.Tensor | npt.ArrayLike
"""The data the layers take: a tensor, or what torch.as_tensor converts (arrays, nested lists, numbers)."""


def at_batch_index(index: tuple[SupportsInt, ...]) -> str:
    """' at batch index (i, j)': where a message's element sits in the caller's batch ('' for
    an unbatched call). Every message of the library words a position this way."""
    return f" at batch index {tuple(int(i) for i in index)}" if index else ""


def at_flat_index(flat: int, batch: tuple[int, ...]) -> str:
    """`at_batch_index` of element `flat` of the batch flattened in C order."""
    return at_batch_index(tuple(np.unravel_index(int(flat), tuple(batch)))) if batch else ""


def _first_bad_index(mask: torch.Tensor) -> str:
    """`at_batch_index` of the first True entry of a batch-shaped mask."""
    if mask.ndim == 0:
        return ""
    return at_batch_index(tuple(int(i) for i in torch.nonzero(mask)[0]))


def as_float64(name: str, value: object) -> torch.Tensor:
    """`value` as a finite float64 tensor."""
    if isinstance(value, torch.Tensor):
        if value.is_complex():
            raise ShapeError(f"{name} must hold real numbers, got complex values", name)
        if not (value.is_floating_point() or value.dtype in (torch.int32, torch.int64)):
            raise ShapeError(f"{name} must hold real numbers, got dtype {value.dtype}", name)
        tensor = value.to(torch.float64)
    else:
        try:
            # Any object: numpy and torch refuse what is not numeric (caught below).
            if np.iscomplexobj(cast(npt.ArrayLike, value)):
                raise ShapeError(f"{name} must hold real numbers, got complex values", name)
            tensor = torch.as_tensor(value, dtype=torch.float64)
        except (TypeError, ValueError, RuntimeError) as error:  # ragged lists, strings, objects
            why = "its rows have different lengths" if "inhomogeneous" in str(error) else str(error)
            raise ShapeError(f"{name} is not a numeric array: {why}", name) from None
    if not torch.isfinite(tensor).all():
        raise NonFiniteError(f"{name} contains NaN or infinity", name)
    return tensor


def matrix(name: str, value: object, rows: int | None = None, cols: int | None = None) -> torch.Tensor:
    """`value` as a float64 tensor of shape (..., rows, cols); None accepts any size."""
    tensor = as_float64(name, value)
    if tensor.ndim < 2:
        raise ShapeError(f"{name} must be a matrix (..., rows, cols), got shape {tuple(tensor.shape)}", name)
    expected = (
        rows if rows is not None else tensor.shape[-2],
        cols if cols is not None else tensor.shape[-1],
    )
    if tuple(tensor.shape[-2:]) != expected:
        raise ShapeError(
            f"{name} must have shape (..., {expected[0]}, {expected[1]}), got {tuple(tensor.shape)}", name
        )
    if 0 in tensor.shape[-2:]:
        raise ShapeError(f"{name} must not be empty, got shape {tuple(tensor.shape)}", name)
    return tensor


def square_matrix(name: str, value: object, size: int | None = None) -> torch.Tensor:
    tensor = matrix(name, value, size, size)
    if tensor.shape[-1] != tensor.shape[-2]:
        raise ShapeError(f"{name} must be square, got shape {tuple(tensor.shape)}", name)
    return tensor


def positive_definite(name: str, value: object, size: int | None = None) -> torch.Tensor:
    """`value` as a symmetric positive definite (..., size, size) tensor, symmetrised.

    Symmetry is required up to a relative tolerance; the returned matrix is (M + M^T) / 2,
    so that gradients are symmetric too.
    """
    tensor = square_matrix(name, value, size)
    asymmetry = (tensor - tensor.mT).abs().amax(dim=(-2, -1))
    scale = tensor.abs().amax(dim=(-2, -1)).clamp_min(torch.finfo(torch.float64).tiny)
    not_symmetric = asymmetry > SYMMETRY_TOLERANCE * scale
    if not_symmetric.any():
        raise NotPositiveDefiniteError(f"{name} is not symmetric{_first_bad_index(not_symmetric)}", name)
    symmetric = (tensor + tensor.mT) / 2
    _, info = torch.linalg.cholesky_ex(symmetric.detach())
    not_definite = info != 0
    if not_definite.any():
        raise NotPositiveDefiniteError(
            f"{name} is not positive definite{_first_bad_index(not_definite)}", name
        )
    return symmetric


def positive_scalar(name: str, value: object) -> torch.Tensor:
    """`value` as a float64 tensor of positive scalars (any batch shape, () for one)."""
    tensor = as_float64(name, value)
    not_positive = tensor <= 0
    if not_positive.any():
        raise NotPositiveError(f"{name} must be positive{_first_bad_index(not_positive)}", name)
    return tensor


def batch_shape(**batched: tuple[torch.Tensor, int]) -> torch.Size:
    """The broadcast batch shape of tensors given as name=(tensor, number of core dims)."""
    shapes = {name: tensor.shape[: tensor.ndim - core] for name, (tensor, core) in batched.items()}
    listed = ", ".join(f"{name} {tuple(shape)}" for name, shape in shapes.items())
    try:
        batch: torch.Size = torch.broadcast_shapes(*shapes.values())  # type: ignore[no-untyped-call]
    except RuntimeError:
        raise ShapeError(f"batch dimensions do not broadcast: {listed}") from None
    if batch.numel() == 0:
        raise ShapeError(f"the batch is empty: {listed}")
    return batch


def positive_int(name: str, value: object) -> int:
    """`value` as a positive int (numpy integers included; bools and floats refused)."""
    if isinstance(value, bool):
        raise ShapeError(f"{name} must be a positive integer, got {value!r}", name)
    try:
        number = operator.index(cast(SupportsIndex, value))
    except TypeError:
        raise ShapeError(f"{name} must be a positive integer, got {value!r}", name) from None
    if number < 1:
        raise ShapeError(f"{name} must be a positive integer, got {value!r}", name)
    return number


def system(A: object, B: object) -> tuple[torch.Tensor, torch.Tensor, int, int]:
    """A (..., n, n) and B (..., n, m) as float64 tensors, with n and m."""
    A = square_matrix("A", A)
    n = A.shape[-1]
    B = matrix("B", B, rows=n)
    return A, B, n, B.shape[-1]
