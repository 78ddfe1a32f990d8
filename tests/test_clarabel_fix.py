"""The diffcp corrections: the PSD permutation fix and the Newton refinement."""

import diffcp
import pytest
import torch
from diffcp import cone_program

from robustlqr.experiments.problems import stable_system
from robustlqr.layers import _clarabel_fix, _refinement, robust_lqr, sdp
from tests.systems import eye


def test_diffcp_1_1_9_inverts_the_psd_permutation_wrongly_from_size_4():
    if diffcp.__version__ != "1.1.9":
        pytest.skip("the known bug is in diffcp 1.1.9")
    assert _clarabel_fix.original_is_broken()
    assert _clarabel_fix.psd_round_trip_is_identity(_clarabel_fix._original_inverse, n=3)


def test_the_installed_inverse_undoes_the_forward_permutation():
    for n in range(1, 9):
        assert _clarabel_fix.psd_round_trip_is_identity(n=n)


def test_the_fix_is_not_applied_twice_or_to_a_correct_diffcp():
    assert _clarabel_fix.apply() is False


def test_refinement_drives_the_residual_to_rounding_level(monkeypatch):
    seen = []
    original = _refinement.refine

    def recording(*args):
        result = original(*args)
        seen.append(result[3:])
        return result

    monkeypatch.setattr(_refinement, "refine", recording)
    A, B = stable_system(3, 3, seed=1)
    with torch.no_grad():
        robust_lqr(A, B, eye(3), eye(3), 40 * eye(6), 0.1, method="sdp")
    ((before, after),) = seen
    assert after <= 1e-12 and after <= before


def test_refinement_is_installed_for_the_layers_solver():
    assert cone_program.solve_internal is _refinement._refined_solve_internal
    assert sdp.SOLVER_ARGS["solve_method"] == "Clarabel"
