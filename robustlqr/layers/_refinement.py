"""Newton refinement of Clarabel's solutions inside diffcp, to near machine precision.

Why: on the robust SDP the gain K = Z^T W^{-1} is much less accurate than the objective. An
interior-point method stops a little off the central path's end, and Clarabel's final
residuals stall around 1e-10 to 1e-8 whatever its tolerances. Measured: perturbing R by 1e-11
moved K by up to 1e-6, so finite differences (and any downstream use of K) saw noise that no
tolerance setting removed.

What: the solution refinement of Busseti, Moursi & Boyd ("Solution refinement at regular points
of conic problems", 2019), in the form diffcp already uses for derivatives. A primal-dual
solution (x, y, s) is the zero of the residual map of the homogeneous embedding,

    N(z) = Q Pi(z) - Pi(z) + z = 0,   z = (x, y - s, 1),

and diffcp builds N's Jacobian M (`_diffcp.M_dense`) to differentiate. Gauss-Newton steps in
(x, y - s), the last entry held at 1, converge quadratically at a regular solution (the same
condition under which the derivative exists); a step is kept only if it lowers |N|, so
refinement never makes a solution worse. Measured: |N| from 6e-8 to 1e-14 in one or two steps,
K noise (spread under 1e-11 perturbations of R) from 1e-6 to 3e-13.

In force by wrapping `diffcp.cone_program.solve_internal` (`_diffcp_corrections.corrected`), for
solve_method "Clarabel" only (the solver the layers use); other solvers' results pass through
unchanged.
"""

import functools
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt
from diffcp import _diffcp, cone_program
from diffcp import cones as cone_lib

MAX_NEWTON_STEPS = 4
RESIDUAL_TARGET = 1e-13
STEP_FRACTIONS = (1.0, 0.5, 0.25, 0.125, 0.0625)
_unrefined_solve_internal = cone_program.solve_internal


def _embedding_matrix(
    A: Any, b: npt.NDArray[np.float64], c: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """Q = [[0, A^T, c], [-A, 0, b], [-c^T, -b^T, 0]], dense."""
    m, n = A.shape
    Q = np.zeros((n + m + 1, n + m + 1))
    dense_A = A.toarray()
    Q[:n, n : n + m] = dense_A.T
    Q[n : n + m, :n] = -dense_A
    Q[:n, -1], Q[n : n + m, -1] = c, b
    Q[-1, :n], Q[-1, n : n + m] = -c, -b
    return Q


@functools.cache
def _psd_indices(size: int) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp], npt.NDArray[np.float64]]:
    """Rows, columns and scales of SCS's vectorisation of a size x size symmetric matrix
    (lower triangle column by column, off-diagonal entries times sqrt(2))."""
    columns, rows = np.triu_indices(size)
    scale = np.where(rows == columns, 1.0, np.sqrt(2.0))
    return rows, columns, scale


def _project_psd(v: npt.NDArray[np.float64], size: int) -> npt.NDArray[np.float64]:
    rows, columns, scale = _psd_indices(size)
    X = np.zeros((size, size))
    X[rows, columns] = v / scale
    X[columns, rows] = v / scale
    eigenvalues, eigenvectors = np.linalg.eigh(X)
    projected: npt.NDArray[np.float64] = (eigenvectors * np.maximum(eigenvalues, 0.0)) @ eigenvectors.T
    return projected[rows, columns] * scale


def _dual_cone_projector(
    cones: list[tuple[str, Any]],
) -> Callable[[npt.NDArray[np.float64]], npt.NDArray[np.float64]]:
    """Projection onto the dual of a product of zero, nonnegative and PSD cones (the cones the
    layers' programs have), faster than diffcp's general one; diffcp's for any other cone."""

    def empty(sizes: Any) -> bool:
        return not any(sizes) if isinstance(sizes, (list, tuple)) else sizes == 0

    if any(
        cone not in (cone_lib.ZERO, cone_lib.POS, cone_lib.PSD) and not empty(sizes) for cone, sizes in cones
    ):
        return lambda v: cone_lib.pi(v, cones, dual=True)

    def project(v: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        out, offset = v.copy(), 0
        for cone, sizes in cones:
            for size in sizes if isinstance(sizes, (list, tuple)) else (sizes,):
                if cone == cone_lib.ZERO:  # dual of {0} is free
                    offset += size
                elif cone == cone_lib.POS:
                    out[offset : offset + size] = np.maximum(v[offset : offset + size], 0.0)
                    offset += size
                elif cone == cone_lib.PSD:
                    length = size * (size + 1) // 2
                    out[offset : offset + length] = _project_psd(v[offset : offset + length], size)
                    offset += length
        return out

    return project


def refine(
    A: Any,
    b: npt.NDArray[np.float64],
    c: npt.NDArray[np.float64],
    cone_dict: dict[str, Any],
    x: npt.NDArray[np.float64],
    y: npt.NDArray[np.float64],
    s: npt.NDArray[np.float64],
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64], float, float]:
    """Refined (x, y, s), with the residual norm |N(z)| before and after."""
    m, n = A.shape
    cones = cone_lib.parse_cone_dict(cone_dict)
    parsed = cone_lib.parse_cone_dict_cpp(cones)
    Q = _embedding_matrix(A, b, c)

    project_dual = _dual_cone_projector(cones)

    def residual(z: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        projected: npt.NDArray[np.float64] = np.concatenate(
            [z[:n], project_dual(z[n : n + m]), np.maximum(z[n + m :], 0.0)]
        )
        return Q @ projected - projected + z

    z = np.concatenate([x, y - s, [1.0]])
    r = residual(z)
    before = after = float(np.linalg.norm(r))
    target = RESIDUAL_TARGET * max(1.0, float(np.abs(z).max()))
    for _ in range(MAX_NEWTON_STEPS):
        if after <= target:
            break
        M = _diffcp.M_dense(Q, parsed, z[:n], z[n : n + m], z[n + m])
        # N is positively homogeneous, so M is singular along z itself: hold w = 1 (drop its
        # column) and its equation, and solve the remaining square system.
        try:
            step = np.append(np.linalg.solve(M[:-1, :-1], -r[:-1]), 0.0)
        except np.linalg.LinAlgError:
            break
        for fraction in STEP_FRACTIONS:
            candidate = z + fraction * step
            r_candidate = residual(candidate)
            norm = float(np.linalg.norm(r_candidate))
            if norm < after:
                break
        else:
            break
        z, r, after = candidate, r_candidate, norm
    u, v = z[:n], z[n : n + m]
    y = project_dual(v)
    return u, y, y - v, before, after


REFINED_STATUSES = ("Solved", "Optimal Inaccurate")


def refined_solve_internal(
    A: Any,
    b: npt.NDArray[np.float64],
    c: npt.NDArray[np.float64],
    cone_dict: dict[str, Any],
    solve_method: str | None = None,
    **kwargs: Any,
) -> dict[str, Any]:
    """diffcp's solve, then refinement of linear cone programs (P None) that Clarabel solved."""
    result: dict[str, Any] = _unrefined_solve_internal(
        A, b, c, cone_dict, solve_method=solve_method, **kwargs
    )
    solved = result["info"]["status"] in REFINED_STATUSES and np.all(np.isfinite(result["x"]))
    if solve_method in ("Clarabel", "CLARABEL") and kwargs.get("P") is None and solved:
        x, y, s, _, _ = refine(A, b, c, cone_dict, result["x"], result["y"], result["s"])
        result["x"], result["y"], result["s"] = x, y, s
    return result
