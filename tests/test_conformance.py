"""Conformance of hipcal's kinematics with independent check values (SPEC §5).

``tests/data/conformance_kinematics.json`` is a copy of the SPEC's
``conformance/kinematics.json``: IK at 8 attitudes (nominal and with a full
error vector, both platforms), FK with errors, and IK with each of the 123
parameters set alone. File units are mm and deg; every check uses the file's
stated tolerance.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from hipcal.kinematics import OK, forward_kinematics, inverse_kinematics
from hipcal.machine import default_machine
from hipcal.motion import gait_attitudes
from hipcal.names import parameter_names
from hipcal.params import ErrorParameters

DATA = json.loads((Path(__file__).parent / "data" / "conformance_kinematics.json")
                  .read_text(encoding="utf-8"))
TOL_MM = DATA["tolerance"]["mm"]
TOL_DEG = DATA["tolerance"]["deg"]
BACKENDS = ("numba", "numpy")
PLATFORMS = (1, 2)
CASES = DATA["cases"]
FK_CASES = DATA["fk_errors"]
SINGLE = DATA["single_parameter"]


@pytest.fixture(scope="module")
def machine():
    return default_machine()


@pytest.fixture(scope="module")
def errors():
    return ErrorParameters.from_file_dict(DATA["errors"])


def _single(name: str, value: float) -> ErrorParameters:
    d = ErrorParameters.zeros().to_file_dict()
    d[name] = value
    return ErrorParameters.from_file_dict(d)


def test_file_layout():
    # The file is what the tests below assume: all 123 names in SPEC order, 8 attitudes.
    assert list(DATA["errors"]) == list(parameter_names(2))
    assert len(CASES) == 8 and len(FK_CASES) == 8
    assert [r["name"] for r in SINGLE["rows"]] == list(parameter_names(2))
    assert TOL_MM > 0 and TOL_DEG > 0


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("platform", PLATFORMS)
@pytest.mark.parametrize("kind", ["nominal", "errors"])
@pytest.mark.parametrize("case", range(len(CASES)))
def test_ik(machine, errors, backend, platform, kind, case):
    c = CASES[case]
    err = errors if kind == "errors" else None
    att = np.deg2rad(np.array(c["attitude_deg"]))
    r = inverse_kinematics(machine, err, att, platform=platform, backend=backend)
    assert r.status.tolist() == [OK]
    # Module displacements (platform-1 slider positions; platform 2 at L - s).
    np.testing.assert_allclose(r.modules[0], c[f"ik_{kind}_p{platform}"], rtol=0, atol=TOL_MM)
    # Per-leg q: this platform's slider position (mm), then five angles (deg).
    want = np.array(c[f"q_{kind}_p{platform}"])
    got = r.q[0]
    np.testing.assert_allclose(got[:, 0], want[:, 0], rtol=0, atol=TOL_MM)
    np.testing.assert_allclose(np.rad2deg(got[:, 1:]), want[:, 1:], rtol=0, atol=TOL_DEG)
    np.testing.assert_allclose(r.sliders[0], want[:, 0], rtol=0, atol=TOL_MM)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("platform", PLATFORMS)
@pytest.mark.parametrize("case", range(len(FK_CASES)))
def test_fk_errors(machine, errors, backend, platform, case):
    c = FK_CASES[case]
    r = forward_kinematics(machine, errors, np.array(c["L_mm"]), platform=platform,
                           backend=backend)
    assert r.status.tolist() == [OK]
    np.testing.assert_allclose(np.rad2deg(r.attitudes[0]), c[f"p{platform}_deg"], rtol=0,
                               atol=TOL_DEG)


@pytest.mark.parametrize("backend", BACKENDS)
def test_fk_all_cases_in_one_batch(machine, errors, backend):
    # The same values from one batched call per platform (batching must not change results).
    mods = np.array([c["L_mm"] for c in FK_CASES])
    for platform in PLATFORMS:
        r = forward_kinematics(machine, errors, mods, platform=platform, backend=backend)
        assert (r.status == OK).all()
        want = np.array([c[f"p{platform}_deg"] for c in FK_CASES])
        np.testing.assert_allclose(np.rad2deg(r.attitudes), want, rtol=0, atol=TOL_DEG)


@pytest.mark.parametrize("backend", BACKENDS)
def test_ik_all_cases_in_one_batch(machine, errors, backend):
    att = np.deg2rad(np.array([c["attitude_deg"] for c in CASES]))
    for platform in PLATFORMS:
        for kind, err in (("nominal", None), ("errors", errors)):
            r = inverse_kinematics(machine, err, att, platform=platform, backend=backend)
            assert (r.status == OK).all()
            want = np.array([c[f"ik_{kind}_p{platform}"] for c in CASES])
            np.testing.assert_allclose(r.modules, want, rtol=0, atol=TOL_MM)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("row", range(len(SINGLE["rows"])),
                         ids=[r["name"] for r in SINGLE["rows"]])
def test_single_parameter(machine, backend, row):
    r = SINGLE["rows"][row]
    err = _single(r["name"], r["value"])
    att = np.deg2rad(np.array(SINGLE["attitude_deg"]))
    for platform in PLATFORMS:
        ik = inverse_kinematics(machine, err, att, platform=platform, backend=backend)
        assert ik.status.tolist() == [OK]
        np.testing.assert_allclose(ik.modules[0], r[f"ik_p{platform}"], rtol=0, atol=TOL_MM,
                                   err_msg=f"{r['name']} = {r['value']}, platform {platform}")


def test_spec_check_values(machine):
    # SPEC §3 check values, given there to 4 decimals.
    home = inverse_kinematics(machine, None, np.zeros(3), platform=1)
    want = [611.3925, 12.7103, -86.1004, 28.9090, 86.8494, 66.1355]
    for leg in range(3):
        q = home.q[0, leg]
        assert abs(q[0] - want[0]) < 5e-5
        np.testing.assert_allclose(np.rad2deg(q[1:]), want[1:], rtol=0, atol=5e-5)
    home2 = inverse_kinematics(machine, None, np.zeros(3), platform=2)
    np.testing.assert_allclose(home2.sliders[0], 202.3925, rtol=0, atol=5e-5)
    np.testing.assert_allclose(home2.q[0, :, 1:], home.q[0, :, 1:], rtol=0, atol=1e-12)
    # t = 0 of the paper-table-iv gait is (3.00014, -10, 25) deg, printed (3, -10, 25).
    t0 = inverse_kinematics(machine, None, gait_attitudes(0.0, "paper-table-iv"), platform=1)
    np.testing.assert_allclose(t0.modules[0], [670.7512, 661.8302, 629.0124], rtol=0, atol=5e-5)
    assert math.isclose(machine.slider_spacing, 409.0)
