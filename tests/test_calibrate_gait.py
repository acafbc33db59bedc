"""calibrate's gait check: compensated commands along the gait and their limit check, or the
recorded reason why not (issue 9: the report formats it and computes nothing)."""

import numpy as np
import pytest

import hipcal.compensate
import hipcal.limits
from hipcal.calibrate import GAIT_LAW, GaitCheck, gait_check
from hipcal.compensate import command_modules
from hipcal.errors import InputError
from hipcal.limits import CheckResult, check_trajectory
from hipcal.machine import default_machine
from hipcal.motion import gait_attitudes, sample_times
from hipcal.simulate import random_errors


def test_gait_check_matches_the_library_calls():
    m = default_machine()
    err = random_errors(m, 3)
    g = gait_check(m, err)
    assert isinstance(g, GaitCheck) and g.law == GAIT_LAW
    t = sample_times(100.0, 1.0, 1.0)
    att = gait_attitudes(t, GAIT_LAW)
    np.testing.assert_array_equal(g.t_s, t)
    np.testing.assert_array_equal(g.attitudes, att)
    nominal = command_modules(m, None, att).modules
    comp = command_modules(m, err, att)
    np.testing.assert_array_equal(g.nominal, nominal)
    np.testing.assert_array_equal(g.compensated, comp.modules)
    assert g.max_correction_mm == np.abs(comp.modules - nominal).max() > 0
    assert g.platform2_miss_deg == np.nanmax(np.abs(comp.residual_deg()[:, 1]))
    ref = check_trajectory(m, err, t, att, modules=comp.modules, period_s=1.0)
    assert isinstance(g.check, CheckResult) and g.checked == "compensated"
    assert [(x.name, x.minimum, x.maximum) for x in g.check.margins] == \
        [(x.name, x.minimum, x.maximum) for x in ref.margins]
    assert g.nominal_failure is g.compensation_failure is g.check_failure is None


def test_gait_check_nominal_and_one_platform():
    g = gait_check(default_machine(), None, "paper-table-iv")
    np.testing.assert_array_equal(g.compensated, g.nominal)
    assert g.max_correction_mm == 0.0 and g.check.ok
    one = default_machine().with_changes(h=(899.0,))
    g1 = gait_check(one, None)
    assert g1.platform2_miss_deg is None and list(g1.check.usage) == [1]


def test_gait_check_unknown_law_raises():
    with pytest.raises(InputError, match="unknown gait law"):
        gait_check(default_machine(), None, "moonwalk")


def _failing(when):
    """command_modules that raises when ``when(errors)`` holds."""
    def fake(machine, errors, attitudes, **kw):
        if when(errors):
            raise InputError("pose 7: leg 12: unreachable")
        return command_modules(machine, errors, attitudes, **kw)
    return fake


def test_gait_check_records_a_failed_compensation(monkeypatch):
    m = default_machine()
    monkeypatch.setattr(hipcal.compensate, "command_modules", _failing(lambda e: e is not None))
    g = gait_check(m, random_errors(m, 3))
    assert g.compensated is None and g.max_correction_mm is None
    assert g.compensation_failure == "pose 7: leg 12: unreachable"
    # the nominal commands are checked instead, with the identified model, and it says so
    assert g.checked == "nominal" and g.check is not None
    np.testing.assert_array_equal(g.check.modules, g.nominal)


def test_gait_check_records_a_failed_check_and_nominal(monkeypatch):
    m = default_machine()

    def no_check(*args, **kw):
        raise InputError("cannot define the joint axes")

    monkeypatch.setattr(hipcal.limits, "check_trajectory", no_check)
    g = gait_check(m, None)
    assert g.check is None and g.check_failure == "cannot define the joint axes"
    assert g.compensated is not None              # no silent fallback to another check
    monkeypatch.setattr(hipcal.compensate, "command_modules", _failing(lambda e: True))
    g = gait_check(m, None)
    assert g.nominal is g.compensated is g.check is None and g.checked == ""
    assert g.nominal_failure == "pose 7: leg 12: unreachable"
