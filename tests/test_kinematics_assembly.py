"""The working assembly (issue 10): IK refuses attitudes past a singularity of dL/dtheta
from home, FK never answers another assembly as OK, and FK(IK(x)) = x over the whole
feasible workspace (IK + static limits), edges included; error-size checks at the public
kinematics entry points."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from hipcal.backend import compiled_kernels
from hipcal.chain import leg_constants
from hipcal.cli.main import main
from hipcal.errors import InputError
from hipcal.identify import attitude_residuals
from hipcal.kinematics import (
    OK,
    OTHER_ASSEMBLY,
    STATUS_MESSAGES,
    _solve_ik,
    fk_jacobian,
    forward_kinematics,
    ik_jacobians,
    inverse_kinematics,
)
from hipcal.limits import joint_usage
from hipcal.machine import default_machine, write_machine
from hipcal.params import ErrorParameters
from hipcal.simulate import random_errors, simulate

BACKENDS = ("numba", "numpy")


def machine_s(limit_deg: float):
    return default_machine().with_changes(s_joint_limit=math.radians(limit_deg))


def raw_sliders(machine, errors, att: np.ndarray, platform: int = 1):
    """IK without the assembly test (the kernel itself): sliders (N, 3), leg status, det."""
    K3 = leg_constants(machine, errors or ErrorParameters.zeros(), platform)
    K3.setflags(write=False)    # as the library passes it: the signature jit.warm() caches
    ik = _solve_ik(K3, np.atleast_2d(att), "numba", 30)
    return ik.q[..., 0], ik.leg_status, ik.det


def feasible(machine, errors, att: np.ndarray, platform: int) -> np.ndarray:
    """What IK and the static limits accept: IK OK (working assembly included), S-joint
    rotation, stroke, conditioning (the default machine has no U-joint limit)."""
    u = joint_usage(machine, errors, att, platform=platform)
    lo, hi = machine.limits.stroke_mm
    with np.errstate(invalid="ignore"):
        return ((u.status == OK).all(axis=1)
                & (np.nan_to_num(u.s_angle, nan=np.inf) <= machine.s_joint_limit).all(axis=1)
                & (u.modules >= lo).all(axis=1) & (u.modules <= hi).all(axis=1)
                & (np.nan_to_num(u.inv_condition) >= machine.limits.min_condition_inverse))


def workspace_samples(machine, errors, platform: int, rng: np.random.Generator,
                      n_rays: int = 48, radius_deg: float = 70.0) -> np.ndarray:
    """Feasible attitudes on the edge of the feasible workspace and inside it.

    Multisection along rays from home: ``lo`` stays feasible and ``hi`` infeasible; each
    pass tries 7 points evenly spaced between them and keeps the section in front of the
    first infeasible one (3 bits per pass, as 3 halvings would), so after 14 passes
    ``lo`` is within 70 deg / 2^42 of the edge (the stroke, an S joint, the conditioning
    bound next to the singularity, or the lever's reach).

    The 15 passes run on the compiled kernels (4x cheaper than numpy on 48 poses; the
    two agree to ~1e-13, below the 1e-12 rad the search resolves), each on all rays'
    points at once (a pass of 7 x 48 poses costs less than twice a pass of 48); the
    samples returned are those the default backend finds feasible.
    """
    d = rng.normal(size=(n_rays, 3))
    d *= math.radians(radius_deg) / np.linalg.norm(d, axis=1, keepdims=True)
    lo, hi = np.zeros(n_rays), np.ones(n_rays)
    rays, frac = np.arange(n_rays), np.arange(1, 8) / 8.0
    with compiled_kernels():
        inside = feasible(machine, errors, d, platform)
        lo[inside] = 1.0
        todo = ~inside
        for _ in range(14):
            pts = lo[:, None] + (hi - lo)[:, None] * frac                  # (n_rays, 7)
            ok = feasible(machine, errors, (d[:, None, :] * pts[..., None]).reshape(-1, 3),
                          platform).reshape(n_rays, 7)
            # grid: lo, the 7 points, hi; the section [first, first + 1] keeps lo
            # feasible and hi infeasible (first: the point before the first infeasible)
            grid = np.concatenate([lo[:, None], pts, hi[:, None]], axis=1)
            first = np.where(ok.all(axis=1), 7, np.argmin(ok, axis=1))
            lo = np.where(todo, grid[rays, first], lo)
            hi = np.where(todo, grid[rays, first + 1], hi)
    edge = d * lo[:, None]
    interior = edge * rng.uniform(0.0, 1.0, size=(n_rays, 1))
    att = np.concatenate([edge, interior])
    return att[feasible(machine, errors, att, platform)]


@pytest.mark.slow
@settings(max_examples=40, deadline=None, derandomize=True)
@given(seed=st.integers(0, 2**31 - 1), scale=st.sampled_from([0.0, 1.0, 5.0]),
       platform=st.sampled_from([1, 2]), s_limit=st.sampled_from([30.0, 45.0]))
@example(seed=3473622, scale=1.0, platform=1, s_limit=45.0)    # CI: FK's start oscillated
def test_fk_of_ik_is_the_identity_on_the_feasible_workspace(seed, scale, platform, s_limit):
    m = machine_s(s_limit)
    errors = random_errors(m, seed=seed, scale=scale)
    att = workspace_samples(m, errors, platform, np.random.default_rng(seed))
    assert att.shape[0] >= 48                     # the edges at least: not vacuous
    ik = inverse_kinematics(m, errors, att, platform=platform)
    assert (ik.status == OK).all()
    for guess in (None, att):
        fk = forward_kinematics(m, errors, ik.modules, platform=platform, guess=guess)
        assert (fk.status == OK).all(), np.degrees(att[fk.status != OK][:3])
        np.testing.assert_allclose(fk.attitudes, att, rtol=0, atol=1e-8)
    # The working assembly is connected to home by straight segments: the pointwise
    # sign test of IK is the component of home (on the feasible workspace).
    # (one IK call on the 10 scaled copies: IK is pose by pose)
    segments = np.linspace(0.05, 0.95, 10)[:, None, None] * att
    assert (inverse_kinematics(m, errors, segments.reshape(-1, 3),
                               platform=platform).status == OK).all()


def test_ik_refuses_gamma_past_the_singularity_45deg_machine(tmp_path, capsys):
    """Issue 10: with 45 deg of S-joint rotation allowed, ik used to answer gamma = -34..-36
    deg (exit 0) with modules that fk answered as gamma ~ -26 / -24 deg."""
    path = tmp_path / "m45.toml"
    write_machine(path, machine_s(45.0))
    src = tmp_path / "a.csv"
    src.write_text("alpha_deg,beta_deg,gamma_deg\n0,0,-20\n0,0,-34\n0,0,-36\n")
    out = tmp_path / "l.csv"
    assert main(["ik", "--machine", str(path), str(src), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "row 2" in err and "outside the working assembly" in err
    assert not out.exists()
    # The library says the same, per pose.
    ik = inverse_kinematics(machine_s(45.0), None, np.radians([[0, 0, -20], [0, 0, -34],
                                                                 [0, 0, -36]]))
    assert ik.status.tolist() == [OK, OTHER_ASSEMBLY, OTHER_ASSEMBLY]
    assert np.isnan(ik.modules[1:]).all()
    assert ik.failures()[0] == (1, 1, STATUS_MESSAGES[OTHER_ASSEMBLY])


@pytest.mark.parametrize("backend", BACKENDS)
def test_fk_of_modules_past_the_singularity_answers_the_working_assembly(backend):
    """The modules of gamma = -34 / -36 deg are those of -26 / -24 deg (nominal machine,
    mirror about the singularity at -30 deg): FK answers the attitude IK accepts."""
    m = machine_s(45.0)
    sliders, st_, _ = raw_sliders(m, None, np.radians([[0, 0, -34], [0, 0, -36]]))
    assert (st_ == OK).all()
    fk = forward_kinematics(m, None, sliders, backend=backend)
    assert (fk.status == OK).all()
    np.testing.assert_allclose(np.degrees(fk.attitudes), [[0, 0, -26], [0, 0, -24]],
                               atol=1e-8)
    # and IK of those attitudes gives the same modules back: one answer each way
    ik = inverse_kinematics(m, None, fk.attitudes, backend=backend)
    np.testing.assert_allclose(ik.modules, sliders, rtol=0, atol=1e-8)


@pytest.mark.parametrize("backend", BACKENDS)
def test_fk_5x_prior_errors_falsifying_example(backend):
    """Issue 10: platform 1, attitude (0, 0, -29) deg, no guess, errors 5x the priors: FK
    returned OK with FK(IK(x)) != x. Now IK refuses x (past the singularity of that error
    vector) or FK gives x back."""
    m = default_machine()
    att = np.radians([[0.0, 0.0, -29.0]])
    seen = set()
    for seed in range(40):
        errors = random_errors(m, seed=seed, scale=5.0)
        ik = inverse_kinematics(m, errors, att, backend=backend)
        seen.add(int(ik.status[0]))
        sliders, _, _ = raw_sliders(m, errors, att)
        fk = forward_kinematics(m, errors, sliders, backend=backend)
        if ik.status[0] == OK:
            assert fk.status[0] == OK
            np.testing.assert_allclose(fk.attitudes, att, rtol=0, atol=1e-9)
        else:
            assert ik.status[0] == OTHER_ASSEMBLY
            # FK of the sliders answers an attitude of the working assembly, not x
            assert fk.status[0] != OK or np.abs(fk.attitudes - att).max() > 1e-3
            if fk.status[0] == OK:
                back = inverse_kinematics(m, errors, fk.attitudes, backend=backend)
                np.testing.assert_allclose(back.modules, sliders, rtol=0, atol=1e-8)
    assert seen == {OK, OTHER_ASSEMBLY}                      # both cases occur


# Nominal platform-1 modules (in the stroke) whose only solution FK finds is past a
# singularity: attitude (34.774, 37.289, -64.842) deg of the other assembly.
OTHER_MODULES = [535.929007, 725.012295, 668.399692]


@pytest.mark.parametrize("backend", BACKENDS)
def test_fk_reports_a_solution_in_another_assembly(backend):
    m = default_machine()
    fk = forward_kinematics(m, None, [OTHER_MODULES], backend=backend)
    # Both backends run the same joint scheme: Newton from home lands on the other
    # solution, which is reported, not returned.
    assert fk.status.tolist() == [OTHER_ASSEMBLY]
    assert np.isnan(fk.attitudes).all() and not fk.success
    with pytest.raises(InputError, match="outside the working assembly"):
        fk.raise_on_failure()
    # The same modules from a guess at that attitude: still not OK.
    fk = forward_kinematics(m, None, [OTHER_MODULES], backend=backend,
                            guess=np.radians([34.774, 37.289, -64.842]))
    assert fk.status.tolist() == [OTHER_ASSEMBLY]


def test_cli_fk_names_the_row_in_another_assembly(tmp_path, capsys):
    src = tmp_path / "l.csv"
    src.write_text("L1_mm,L2_mm,L3_mm\n596.042036398,596.042036398,596.042036398\n"
                   + ",".join(map(str, OTHER_MODULES)) + "\n")
    out = tmp_path / "a.csv"
    assert main(["fk", str(src), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "row 2" in err and "outside the working assembly" in err
    assert not out.exists()


@pytest.mark.parametrize("backend", BACKENDS)
def test_fk_far_from_home_converges_by_continuation(backend):
    """gamma ~ 49 deg (45 deg machine, in its limits): Newton from home did not converge;
    the continuation along the slider path from home finds the pose."""
    m = machine_s(45.0)
    att = np.radians([[5.79, -4.3, 49.48], [1.41, -9.58, 48.41]])
    assert feasible(m, None, att, 1).all()
    ik = inverse_kinematics(m, None, att, backend=backend)
    fk = forward_kinematics(m, None, ik.modules, backend=backend)
    assert (fk.status == OK).all()
    np.testing.assert_allclose(fk.attitudes, att, rtol=0, atol=1e-9)
    assert (fk.iterations > 40).all()          # the continuation steps are counted


def test_ik_assembly_status_numba_and_numpy_agree():
    m = default_machine()
    rng = np.random.default_rng(5)
    att = np.radians(rng.uniform([-20, -20, -45], [20, 20, 40], size=(400, 3)))
    a = inverse_kinematics(m, random_errors(m, 3), att, backend="numba")
    b = inverse_kinematics(m, random_errors(m, 3), att, backend="numpy")
    np.testing.assert_array_equal(a.leg_status, b.leg_status)
    assert (a.status == OTHER_ASSEMBLY).sum() > 20 and (a.status == OK).sum() > 200
    np.testing.assert_allclose(a.modules, b.modules, rtol=0, atol=1e-9)
    # the kernels' det has the sign of det(dL/dtheta) (cos beta > 0)
    ok = a.status == OK
    _, dl, _ = ik_jacobians(m, random_errors(m, 3), att[ok])
    home = np.sign(np.linalg.det(ik_jacobians(m, random_errors(m, 3), np.zeros(3))[1]))
    assert (np.sign(np.linalg.det(dl)) == home).all()
    _, _, det = raw_sliders(m, random_errors(m, 3), att[~ok])
    assert (np.sign(det[(np.isfinite(det))]) != home).sum() == (a.status == OTHER_ASSEMBLY).sum()


# ----------------------------------------------------------------------------------------
# error sizes at the public entry points (issue 10: dl_11 = -400 was accepted)


def _lever_error(value_mm: float) -> ErrorParameters:
    return ErrorParameters.zeros().replace(dl_11=value_mm)


@pytest.mark.parametrize("call", ["ik", "fk", "ik_jacobians", "fk_jacobian", "simulate"])
def test_public_kinematics_refuse_a_lever_error_longer_than_the_lever(call):
    m = default_machine()
    e = _lever_error(-400.0)
    att = np.radians([[1.0, -2.0, 3.0]])
    mods = inverse_kinematics(m, None, att).modules
    f = {"ik": lambda: inverse_kinematics(m, e, att),
         "fk": lambda: forward_kinematics(m, e, mods),
         "ik_jacobians": lambda: ik_jacobians(m, e, att),
         "fk_jacobian": lambda: fk_jacobian(m, e, mods),
         "simulate": lambda: simulate(m, e, att)}[call]
    with pytest.raises(InputError, match="not a small error") as exc:
        f()
    assert exc.value.column == "dl_11"


def test_check_sizes_false_is_the_estimators_unchecked_path():
    # 80 mm is beyond the 72 mm bound (half the 144 mm ra) but a possible trial step.
    m = default_machine()
    e = _lever_error(80.0)
    att = np.radians([[1.0, -2.0, 3.0]])
    with pytest.raises(InputError, match="dl_11"):
        inverse_kinematics(m, e, att)
    ik = inverse_kinematics(m, e, att, check_sizes=False)
    assert ik.success
    fk = forward_kinematics(m, e, ik.modules, check_sizes=False)
    np.testing.assert_allclose(fk.attitudes, att, rtol=0, atol=1e-10)
    _, jac = fk_jacobian(m, e, ik.modules, check_sizes=False)
    assert np.isfinite(jac).all()
    # The estimators' residuals take such a trial vector.
    ds = simulate(m, ErrorParameters.zeros(), np.radians([[1.0, -2.0, 3.0],
                                                         [-2.0, 1.0, 10.0]])).dataset
    r = attitude_residuals(m, e, ds)
    assert np.isfinite(r.r).all() and np.abs(r.r).max() > 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_not_converged_stays_distinct_from_other_assembly(backend):
    # beyond every reach: a failure (numba's nested scheme stops NOT_CONVERGED, numpy's
    # on a leg's wrong branch), never OK and never the assembly status
    fk = forward_kinematics(default_machine(), None, [[450.0, 800.0, 450.0]], backend=backend)
    assert fk.status[0] not in (OK, OTHER_ASSEMBLY)
