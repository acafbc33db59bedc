"""compensate: the --platform both commands come from one Newton solver (solve_both)."""

from __future__ import annotations

import numpy as np
import pytest

from hipcal.compensate import command_modules, solve_both
from hipcal.errors import SolveError
from hipcal.kinematics import forward_kinematics
from hipcal.machine import default_machine
from hipcal.motion import trajectory
from hipcal.params import ErrorParameters
from hipcal.transforms import rotation_log


def _targets() -> tuple[np.ndarray, np.ndarray]:
    att = trajectory("iso14242-paper").attitudes
    return att, 0.9 * att + np.deg2rad(0.3)


def test_both_with_two_targets_on_the_nominal_machine_converges() -> None:
    """Regression: different targets for the two platforms of the nominal machine (a
    compromise with a residual). The former Gauss-Newton stalled at FK's noise floor on
    pose 9 (`hipcal ik --platform both` exited 1); Newton reaches a stationary point."""
    m = default_machine()
    e = ErrorParameters.zeros(2)
    att, att2 = _targets()
    cmd = command_modules(m, None, att, platform="both", attitudes2=att2)
    assert np.array_equal(cmd.desired[:, 1], att2)
    same, terms = solve_both(m, e, att, att2)
    assert np.array_equal(same.modules, cmd.modules)
    grad = terms[0].grad + terms[1].grad
    assert np.abs(grad).max() < 1e-8 * np.abs(terms[0].grad).max()      # FK noise floor

    def cost(modules: np.ndarray) -> np.ndarray:
        out = 0.0
        for j, target in ((1, att), (2, att2)):
            fk = forward_kinematics(m, e, modules, platform=j, guess=cmd.reached[:, j - 1])
            out = out + (rotation_log(target, fk.attitudes) ** 2).sum(axis=1)
        return out

    base = cost(cmd.modules)
    assert base.max() > 1e-6                    # a real compromise: neither target is met
    for d in np.eye(3) * 1e-3:
        assert np.all(cost(cmd.modules + d) > base) and np.all(cost(cmd.modules - d) > base)


def test_solve_both_without_terms_gives_the_same_commands() -> None:
    m = default_machine()
    e = ErrorParameters.zeros(2).replace(dL_21=-0.5, dL_13=0.3)
    att, _ = _targets()
    with_terms, terms = solve_both(m, e, att)
    plain, none = solve_both(m, e, att, terms=False)
    assert none is None and terms is not None
    assert np.array_equal(with_terms.modules, plain.modules)
    assert np.array_equal(with_terms.reached, plain.reached)


def test_both_names_the_pose_that_does_not_converge() -> None:
    m = default_machine()
    att, att2 = _targets()
    with pytest.raises(SolveError, match="did not converge in 1 iterations") as info:
        command_modules(m, None, att, platform="both", attitudes2=att2, max_iter=1)
    assert info.value.index is not None and 0 <= info.value.index < len(att)
