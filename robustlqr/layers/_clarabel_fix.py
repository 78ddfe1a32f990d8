"""Correct dual variables from Clarabel inside diffcp, for PSD cones of size 4 and more.

diffcp hands Clarabel a cone program whose PSD rows it has permuted from SCS's order (lower
triangle, column-wise) to Clarabel's (upper triangle, column-wise), and permutes the solution's
y and s back afterwards. In diffcp 1.1.9, `cone_program.inverse_permute_psd_solution` applies
the inverse of the permutation it should apply. For sizes up to 3 the permutation is its own
inverse, so the bug hides; from size 4 on, y and s come back scrambled. Primal values stay
right, but every derivative (they all use y and s) is wrong: a directional derivative of LMI-LQR's
cost came out -21.9 instead of -1.717.

The fix is guarded by behaviour, not by a version string: `psd_round_trip_is_identity` maps a
known vector through diffcp's own forward permutation and its inverse. Only if that round trip
fails is the inverse replaced, by one derived from diffcp's own forward permutation, so a diffcp
release that fixes the bug (or changes the forward permutation) is left untouched. It is put in
place only around the layers' solves (`_diffcp_corrections.corrected`).
"""

import functools
from collections.abc import Callable
from typing import Any, cast

import numpy as np
import numpy.typing as npt
import scipy.sparse as sparse
from diffcp import cone_program

PROBE_SIZE = 4
_original_inverse = cone_program.inverse_permute_psd_solution

Inverse = Callable[
    [npt.NDArray[np.float64], npt.NDArray[np.float64], int, int],
    tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]],
]
"""The signature of `cone_program.inverse_permute_psd_solution`: (y, s, n, row_offset) -> (y, s)."""


@functools.cache
def _forward_permutation(n: int) -> npt.NDArray[np.integer[Any]]:
    """forward[k] = the row that diffcp moves SCS's row k of an n x n PSD block to."""
    rows = n * (n + 1) // 2
    identity = sparse.identity(rows, format="csc")
    permuted, _ = cone_program.permute_psd_rows(identity, np.zeros(rows), n, 0)
    return cast(npt.NDArray[np.integer[Any]], permuted.tocsc().indices.copy())


def _inverse_permute_psd_solution(
    y: npt.NDArray[np.float64], s: npt.NDArray[np.float64], n: int, row_offset: int
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """y and s of one PSD block, from Clarabel's row order back to SCS's."""
    forward = _forward_permutation(n)
    block = slice(row_offset, row_offset + len(forward))
    new_y, new_s = np.copy(y), np.copy(s)
    new_y[block] = y[row_offset + forward]
    new_s[block] = s[row_offset + forward]
    return new_y, new_s


def psd_round_trip_is_identity(inverse: Inverse | None = None, n: int = PROBE_SIZE) -> bool:
    """True if `inverse` (default: diffcp's current one) undoes diffcp's forward permutation."""
    inverse = inverse or cone_program.inverse_permute_psd_solution
    rows = n * (n + 1) // 2
    in_scs_order = np.arange(1.0, rows + 1.0)
    in_clarabel_order = np.empty(rows)
    in_clarabel_order[_forward_permutation(n)] = in_scs_order
    y, s = inverse(in_clarabel_order, in_clarabel_order, n, 0)
    return bool(np.array_equal(y, in_scs_order) and np.array_equal(s, in_scs_order))


def replacement_inverse() -> Inverse | None:
    """The corrected inverse if diffcp's current one fails the round trip, else None."""
    return None if psd_round_trip_is_identity() else _inverse_permute_psd_solution


def original_is_broken() -> bool:
    """Whether the inverse that diffcp shipped fails the round trip (for tests and reports)."""
    return not psd_round_trip_is_identity(_original_inverse)
