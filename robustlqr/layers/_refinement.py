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

Installed by wrapping `diffcp.cone_program.solve_internal`, for solve_method "Clarabel" only
(the solver the layers use); other solvers' results pass through unchanged.
"""

import numpy as np
import scipy.sparse as sparse
from diffcp import _diffcp, cone_program
from diffcp import cones as cone_lib

MAX_NEWTON_STEPS = 4
STEP_FRACTIONS = (1.0, 0.5, 0.25, 0.125, 0.0625)
_unrefined_solve_internal = cone_program.solve_internal


def _embedding_matrix(A, b, c) -> np.ndarray:
    return np.asarray(
        sparse.bmat(
            [[None, A.T, c[:, None]], [-A, None, b[:, None]], [-c[None, :], -b[None, :], None]]
        ).todense()
    )


def refine(A, b, c, cone_dict, x, y, s) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
    """Refined (x, y, s), with the residual norm |N(z)| before and after."""
    m, n = A.shape
    cones = cone_lib.parse_cone_dict(cone_dict)
    parsed = cone_lib.parse_cone_dict_cpp(cones)
    Q = _embedding_matrix(A, b, c)

    def residual(z):
        projected = cone_program.pi((z[:n], z[n : n + m], z[n + m :]), cones)
        return Q @ projected - projected + z

    z = np.concatenate([x, y - s, [1.0]])
    r = residual(z)
    before = after = float(np.linalg.norm(r))
    for _ in range(MAX_NEWTON_STEPS):
        M = _diffcp.M_dense(Q, parsed, z[:n], z[n : n + m], z[n + m])
        # N is positively homogeneous, so M is singular along z itself: keep w = 1 fixed
        # and solve for the (u, v) step in the least-squares sense.
        step = np.append(np.linalg.lstsq(M[:, :-1], -r, rcond=None)[0], 0.0)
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
    y = cone_lib.pi(v, cones, dual=True)
    return u, y, y - v, before, after


def _refined_solve_internal(A, b, c, cone_dict, solve_method=None, **kwargs):
    result = _unrefined_solve_internal(A, b, c, cone_dict, solve_method=solve_method, **kwargs)
    if solve_method in ("Clarabel", "CLARABEL") and np.all(np.isfinite(result["x"])):
        x, y, s, _, _ = refine(A, b, c, cone_dict, result["x"], result["y"], result["s"])
        result["x"], result["y"], result["s"] = x, y, s
    return result


def install() -> None:
    cone_program.solve_internal = _refined_solve_internal
