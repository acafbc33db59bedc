"""Attitude residuals and identifiability (SPEC §7.2, §7.3, issue 3).

Every dataset here is simulated (seeded) with :func:`hipcal.simulate.simulate`;
expensive analyses and fits are module-scoped fixtures shared by the tests.
"""

from __future__ import annotations

import numpy as np
import pytest

from hipcal.identify import (
    COMBINED,
    IDENTIFIABLE,
    NOT_OBSERVABLE,
    attitude_residuals,
    identifiability,
)
from hipcal.machine import default_machine
from hipcal.motion import poses_from_spec, random_attitudes
from hipcal.names import parameter_names
from hipcal.params import ErrorParameters, prior_std
from hipcal.simulate import random_errors, simulate

LEGS = [f"{j}{i}" for j in (1, 2) for i in (1, 2, 3)]
#: Per leg, the 8 parameters with no first-order effect on the attitudes (SPEC §4).
STRUCTURAL_NULL = ("dal1", "dal2", "dal3", "dal4", "dal5", "da2", "da3", "da4")


@pytest.fixture(scope="module")
def machine():
    return default_machine()


def _nominal_dataset(machine, spec: str):
    """Noise-free measurements of the nominal machine on a pose set, both platforms."""
    return simulate(machine, ErrorParameters.zeros(), poses_from_spec(spec), noise_deg=0,
                    noise_mm=0).dataset


@pytest.fixture(scope="module")
def idn_random50(machine):
    return identifiability(machine, _nominal_dataset(machine, "random:50"))


@pytest.fixture(scope="module")
def idn_gait10(machine):
    return identifiability(machine, _nominal_dataset(machine, "gait:10"))


# ----------------------------------------------------------------------------------------
# identifiability (SPEC §7.3)


def test_rank_54_on_random50(idn_random50):
    idn = idn_random50
    assert len(idn.names) == 123
    assert idn.n_residuals == 50 * 2 * 3
    assert idn.rank == 54
    # The rank is what the spectrum says at the documented threshold, not a constant.
    s = idn.singular_values
    assert s.shape == (123,)
    assert s[53] > idn.rtol * s[0] > s[54]
    assert len(idn.base) == 54 and len(set(idn.base)) == 54
    assert idn.condition == pytest.approx(s[0] / s[53])
    assert idn.condition < 1e5


def test_structural_null_parameters_not_observable(idn_random50):
    idn = idn_random50
    cls = dict(zip(idn.names, idn.classes, strict=True))
    expected = {f"{p}_{leg}" for leg in LEGS for p in STRUCTURAL_NULL}
    assert len(expected) == 48
    assert {n for n, c in cls.items() if c == NOT_OBSERVABLE} == expected
    # A not-observable parameter is never in the base set.
    assert not expected & set(idn.base)
    # Every other parameter is either identifiable or combined: the classes are complete.
    assert set(idn.classes) <= {IDENTIFIABLE, COMBINED, NOT_OBSERVABLE}
    assert idn.count(IDENTIFIABLE) + idn.count(COMBINED) == 123 - 48


def test_slider_zero_and_ujoint_height_are_combined(idn_random50):
    """dL_ji and drb_z_ji move the same point along the same axis: combined (SPEC §4)."""
    idn = idn_random50
    k = {n: i for i, n in enumerate(idn.names)}
    for leg in LEGS:
        a, b = f"dL_{leg}", f"drb_z_{leg}"
        assert idn.classes[k[a]] == COMBINED
        assert idn.classes[k[b]] == COMBINED
        assert b in idn.combined_with[k[a]]
        assert a in idn.combined_with[k[b]]
        # They are not both in the base set: one of them is redundant.
        assert not {a, b} <= set(idn.base)


def test_gait10_same_rank_but_badly_conditioned(idn_gait10, idn_random50):
    assert idn_gait10.n_residuals == 60
    assert idn_gait10.rank == 54
    assert idn_gait10.condition > 1e5
    assert idn_random50.condition < 1e5


def test_identifiability_rank_bounded_by_measurements(machine):
    """Three groups of two platforms: 18 scalar measurements cannot determine more."""
    ds = simulate(machine, ErrorParameters.zeros(), poses_from_spec("gait:3"), noise_deg=0,
                  noise_mm=0).dataset
    idn = identifiability(machine, ds)
    assert idn.n_residuals == 18
    assert idn.rank == 18


# ----------------------------------------------------------------------------------------
# residual Jacobian (SPEC §7.2)


def test_residual_jacobian_matches_central_differences(machine):
    """``attitude_residuals(...).jac`` against central differences of ``.r``.

    Evaluated away from the nominal machine (a random error vector) on noisy data,
    so the rotation-log Jacobian and the second-order effects of the twist errors
    are exercised. Step: 1 % of each parameter's prior std (5e-3 mm, 3.5e-5 rad).
    Truncation error is O(h^2) relative (~1e-8 seen), and the FK Newton tolerance
    (~1e-12 rad against a residual scale of ~2e-5 rad) adds ~1e-7/h absolute, far
    below 1e-5 of any column that has a first-order effect; a much smaller step
    (1e-5 of the prior) lets that solver noise dominate the weakest columns.
    """
    truth = random_errors(machine, seed=7)
    targets = np.vstack([poses_from_spec("gait:4"), random_attitudes(4, seed=5)])
    ds = simulate(machine, truth, targets, noise_deg=0.05, repeats=2, seed=3).dataset
    at = random_errors(machine, seed=8)
    res = attitude_residuals(machine, at, ds)
    sp = prior_std(machine)
    jac = res.jac
    assert jac.shape == (ds.n_groups * 2 * 3, 123)
    fd = np.empty_like(jac)
    for k in range(123):
        h = 1e-2 * sp[k]
        v = at.values.copy()
        v[k] += h
        rp = attitude_residuals(machine, at.with_values(v), ds, jacobian=False).r
        v[k] -= 2 * h
        rm = attitude_residuals(machine, at.with_values(v), ds, jacobian=False).r
        fd[:, k] = (rp - rm) / (2 * h)
    # Compare in prior-scaled units so that mm and rad columns are commensurate.
    js, fs = jac * sp, fd * sp
    col = np.linalg.norm(js, axis=0)
    err = np.linalg.norm(fs - js, axis=0)
    assert np.abs(fs - js).max() <= 1e-5 * np.abs(js).max()
    # Per column: relative 1e-5, with an absolute floor of 1e-9 of the largest column
    # for the near-null columns (twist errors, ~1e-7 of the largest) whose FD value
    # is FK solver noise.
    assert np.all(err <= 1e-5 * col + 1e-9 * col.max()), \
        [parameter_names(2)[i] for i in np.flatnonzero(err > 1e-5 * col + 1e-9 * col.max())]


def test_residuals_zero_at_truth_without_noise(machine):
    truth = random_errors(machine, seed=4)
    ds = simulate(machine, truth, poses_from_spec("gait:5"), noise_deg=0, noise_mm=0).dataset
    assert np.abs(attitude_residuals(machine, truth, ds, jacobian=False).r).max() < 1e-6
    nominal = attitude_residuals(machine, ErrorParameters.zeros(), ds, jacobian=False).r
    assert np.abs(nominal).max() > 100      # > 0.3 deg against a 0.003 deg noise


# ----------------------------------------------------------------------------------------
# many rows (issue 13): R factor in blocks, closed-form sensitivity, memory bound


@pytest.fixture(scope="module")
def noisy_random60(machine):
    return simulate(machine, random_errors(machine, seed=3), poses_from_spec("random:60"),
                    noise_deg=0.003, seed=3).dataset


@pytest.mark.parametrize("per", [1, 7, 25])
def test_blocked_identifiability_matches_one_piece(machine, noisy_random60, per):
    """QR of [R; J_block] block by block gives the analysis of the whole Jacobian: same
    rank, spectrum, condition number and classes; partner sets and the base set's span
    agree too (ties between symmetric legs may order them differently)."""
    from hipcal.identify import identifiability as ident

    a = ident(machine, noisy_random60)
    b = ident(machine, noisy_random60, block_groups=per)
    assert b.rank == a.rank == 54 and b.n_residuals == a.n_residuals
    np.testing.assert_allclose(b.singular_values, a.singular_values, rtol=1e-9,
                               atol=1e-12 * a.singular_values[0])
    assert b.condition == pytest.approx(a.condition, rel=1e-8)
    assert b.classes == a.classes
    assert [set(x) for x in b.combined_with] == [set(x) for x in a.combined_with]
    res = attitude_residuals(machine, ErrorParameters.zeros(), noisy_random60)
    j = res.jac * prior_std(machine, parameter_names())
    cols = [parameter_names().index(n) for n in b.base]
    assert np.linalg.matrix_rank(j[:, cols], tol=1e-7 * a.singular_values[0]) == a.rank


def test_blocked_identifiability_is_automatic_above_block_rows(machine, noisy_random60,
                                                               monkeypatch):
    import hipcal.identify as idmod

    a = identifiability(machine, noisy_random60)
    monkeypatch.setattr(idmod, "BLOCK_ROWS", 60)
    b = identifiability(machine, noisy_random60)
    assert b.rank == a.rank and b.classes == a.classes
    np.testing.assert_allclose(b.singular_values, a.singular_values, rtol=1e-9,
                               atol=1e-12 * a.singular_values[0])


def test_identifiability_spectrum_is_that_of_the_jacobian(machine, noisy_random60):
    """Many more rows than parameters: the spectrum equals the Jacobian's own SVD (the R
    factor is cut to P rows, never an M x M factor)."""
    from hipcal.identify import identifiability_from_jacobian

    res = attitude_residuals(machine, ErrorParameters.zeros(), noisy_random60)
    j = res.jac * prior_std(machine, parameter_names())
    idn = identifiability_from_jacobian(j, parameter_names())
    s = np.linalg.svd(j, compute_uv=False)
    np.testing.assert_allclose(idn.singular_values, s, rtol=1e-9, atol=1e-12 * s[0])


def test_attitude_sensitivity_equals_the_linear_solve():
    from hipcal.identify import attitude_sensitivity

    rng = np.random.default_rng(0)
    a = rng.normal(size=(50, 3, 3)) + 3.0 * np.eye(3)
    b = rng.normal(size=(50, 3, 123))
    np.testing.assert_allclose(attitude_sensitivity(a, b), -np.linalg.solve(a, b),
                               rtol=1e-12, atol=1e-12)


def test_check_memory_refuses_before_starting(machine, noisy_random60, monkeypatch):
    import hipcal.identify as idmod
    from hipcal.errors import InputError
    from hipcal.identify import check_memory

    need = check_memory(noisy_random60, 123)
    assert need == 3 * int(noisy_random60.measured.sum()) * 123 * 8 * idmod.CALIBRATION_COPIES
    monkeypatch.setattr(idmod, "MEMORY_LIMIT_BYTES", need - 1)
    with pytest.raises(InputError, match=r"limit of 0 GiB; split the data into parts of at "
                                         r"most \d+ groups"):
        check_memory(noisy_random60, 123)


def test_residuals_match_only_their_own_dataset(machine, noisy_random60):
    import dataclasses

    from hipcal.identify import residuals_match

    noise = np.deg2rad(0.003)
    res = attitude_residuals(machine, ErrorParameters.zeros(), noisy_random60, noise=noise)
    assert residuals_match(res, noisy_random60, noise)
    assert not residuals_match(res, noisy_random60, 2 * noise)
    moved = dataclasses.replace(noisy_random60, attitudes=noisy_random60.attitudes + 1e-4)
    assert not residuals_match(res, moved, noise)
    assert not residuals_match(res, noisy_random60.subset(np.arange(30)), noise)
