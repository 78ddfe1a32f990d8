"""The diffcp corrections: the PSD permutation fix and the Newton refinement."""

import diffcp
import pytest
import torch
from diffcp import cone_program

from robustlqr.experiments.problems import stable_system
from robustlqr.layers import _clarabel_fix, _diffcp_corrections, _refinement, robust_lqr
from tests.systems import eye


def test_diffcp_1_1_9_inverts_the_psd_permutation_wrongly_from_size_4():
    if diffcp.__version__ != "1.1.9":
        pytest.skip("the known bug is in diffcp 1.1.9")
    assert _clarabel_fix.original_is_broken()
    assert _clarabel_fix.psd_round_trip_is_identity(_clarabel_fix._original_inverse, n=3)


def test_the_installed_inverse_undoes_the_forward_permutation():
    with _diffcp_corrections.corrected():
        for n in range(1, 9):
            assert _clarabel_fix.psd_round_trip_is_identity(n=n)
        assert _clarabel_fix.replacement_inverse() is None  # in place: nothing more to correct


def test_the_corrections_are_in_force_only_inside_corrected():
    diffcps_own = (cone_program.solve_internal, cone_program.inverse_permute_psd_solution)
    with _diffcp_corrections.corrected():
        with _diffcp_corrections.corrected():  # nested: one installation
            assert cone_program.solve_internal is _refinement.refined_solve_internal
        assert cone_program.solve_internal is _refinement.refined_solve_internal
        if _clarabel_fix.original_is_broken():
            assert cone_program.inverse_permute_psd_solution is not diffcps_own[1]
    assert (cone_program.solve_internal, cone_program.inverse_permute_psd_solution) == diffcps_own
    A, B = stable_system(2, 1, seed=0)
    robust_lqr(A, B, eye(2), eye(1), 50 * eye(3), 0.1, method="sdp")
    assert (cone_program.solve_internal, cone_program.inverse_permute_psd_solution) == diffcps_own


def test_another_diffcp_release_is_refused(monkeypatch):
    monkeypatch.setattr(_diffcp_corrections, "version", lambda name: "1.2.0")
    with pytest.raises(RuntimeError, match="written for diffcp 1.1.x, this is 1.2.0"):
        with _diffcp_corrections.corrected():
            pass
    assert cone_program.solve_internal is not _refinement.refined_solve_internal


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
