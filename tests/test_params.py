"""The 123 error parameters (SPEC §4) and the model file (SPEC §10.3)."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from hipcal.errors import InputError
from hipcal.kinematics import forward_kinematics, inverse_kinematics
from hipcal.machine import default_machine
from hipcal.model import Model, model_from_dict, model_json, read_model, write_model
from hipcal.motion import random_attitudes
from hipcal.names import ALL_NAMES, LEG_PARAMETERS, is_angle_name, parameter_names
from hipcal.params import ErrorParameters, prior_std

# SPEC §4 table, written out.
BLOCK = ("dL", "dl", "dra_x", "dra_y", "dra_z", "drb_x", "drb_y", "drb_z", "db",
         "da1", "da2", "da3", "da4", "da5", "dal1", "dal2", "dal3", "dal4", "dal5")
ANGLE_BASES = {"db", "dal1", "dal2", "dal3", "dal4", "dal5"}


def random_errors(seed: int, n_platforms: int = 2) -> ErrorParameters:
    z = ErrorParameters.zeros(n_platforms)
    std = np.where(z.is_angle, math.radians(0.2), 0.5)
    return z.with_values(np.random.default_rng(seed).normal(0.0, std))


def test_names_in_spec_order():
    names = parameter_names()
    assert len(names) == 123 == len(set(names)) == len(ALL_NAMES)
    assert LEG_PARAMETERS == BLOCK
    assert names[:19] == (
        "dL_11", "dl_11", "dra_x_11", "dra_y_11", "dra_z_11", "drb_x_11", "drb_y_11",
        "drb_z_11", "db_11", "da1_11", "da2_11", "da3_11", "da4_11", "da5_11", "dal1_11",
        "dal2_11", "dal3_11", "dal4_11", "dal5_11")
    for k, leg in enumerate(("11", "12", "13", "21", "22", "23")):
        assert names[19 * k: 19 * (k + 1)] == tuple(f"{p}_{leg}" for p in BLOCK)
    assert names[114] == "dX_o1"
    assert names[114:120] == ("dX_o1", "dY_o1", "dZ_o1", "dX_o2", "dY_o2", "dZ_o2")
    assert names[120:] == ("dd_1", "dd_2", "dd_3")
    assert parameter_names(2) == names


def test_one_platform_names():
    names = parameter_names(1)
    assert len(names) == 63
    assert names[:57] == parameter_names(2)[:57]
    assert names[57:] == ("dX_o1", "dY_o1", "dZ_o1", "dd_1", "dd_2", "dd_3")
    assert ErrorParameters.zeros(1).n_platforms == 1


def test_angle_names():
    for n in parameter_names():
        base = n.rsplit("_", 1)[0]
        assert is_angle_name(n) == (base in ANGLE_BASES or base == "dd"), n
    assert sum(map(is_angle_name, parameter_names())) == 6 * 6 + 3
    z = ErrorParameters.zeros()
    np.testing.assert_array_equal(z.is_angle, [is_angle_name(n) for n in z.names])


def test_units_rad_in_code_deg_in_files():
    d = ErrorParameters.zeros().to_file_dict()
    d.update({"db_11": 0.2, "dal3_22": -0.1, "dd_2": 0.05, "dl_13": 0.3, "dX_o2": -0.4})
    e = ErrorParameters.from_file_dict(d)
    assert e["db_11"] == math.radians(0.2)
    assert e["dal3_22"] == math.radians(-0.1)
    assert e["dd_2"] == math.radians(0.05)
    assert e["dl_13"] == 0.3 and e["dX_o2"] == -0.4
    back = e.to_file_dict()
    assert list(back) == list(e.names)
    for k in ("db_11", "dal3_22", "dd_2", "dl_13", "dX_o2"):
        assert math.isclose(back[k], d[k], rel_tol=1e-15)
    with pytest.raises(ValueError):
        e.values[0] = 1.0  # read-only


def test_error_vector_accessors():
    e = random_errors(3)
    assert e.leg_blocks().shape == (2, 3, 19)
    np.testing.assert_array_equal(e.leg_blocks()[1, 2], e.values[5 * 19: 6 * 19])
    leg = e.leg(2, 3)
    assert list(leg) == list(BLOCK) and leg["db"] == e["db_23"]
    np.testing.assert_array_equal(e.platform_offsets(), e.values[114:120].reshape(2, 3))
    np.testing.assert_array_equal(e.module_angles(), e.values[120:])
    assert e.replace(dl_11=1.5)["dl_11"] == 1.5 and e["dl_11"] != 1.5
    with pytest.raises(KeyError, match="dQ_11"):
        e.index("dQ_11")
    with pytest.raises(ValueError):
        ErrorParameters(parameter_names(), np.zeros(122))
    one = random_errors(4, n_platforms=1)
    assert one.leg_blocks().shape == (1, 3, 19) and one.platform_offsets().shape == (1, 3)


def test_error_parameters_compare_by_value():
    # BUG (reported): ErrorParameters is a dataclass with eq=True and an ndarray field, so
    # == raises "truth value of an array ... is ambiguous" instead of comparing.
    a = random_errors(5)
    assert a == a.with_values(a.values.copy())
    assert a != a.replace(dl_11=a["dl_11"] + 1.0)


def test_prior_std():
    m = default_machine()
    s = prior_std(m)
    assert s.shape == (123,)
    z = ErrorParameters.zeros()
    np.testing.assert_array_equal(s[~z.is_angle], 0.5)
    np.testing.assert_allclose(s[z.is_angle], math.radians(0.2), rtol=1e-15)
    m2 = m.with_changes(prior_overrides={"dl_11": 0.05, "dd_3": math.radians(0.01)})
    s2 = prior_std(m2)
    assert s2[z.index("dl_11")] == 0.05 and s2[z.index("dd_3")] == math.radians(0.01)
    assert prior_std(m.with_changes(h=(899.0,))).shape == (63,)


# ----------------------------------------------------------------------------------------
# Model file


def test_model_json_round_trip(tmp_path):
    e = random_errors(7)
    cal = {"method": "map", "dataset_sha256": "ab" * 32, "rank": 54, "metrics": {"rms": 0.01}}
    model = Model(default_machine().with_changes(l=330.0), e, cal)
    p = tmp_path / "model.json"
    write_model(p, model)
    d = json.loads(p.read_text(encoding="utf-8"))
    assert d["format"] == "hipcal-model" and d["version"] == 1
    assert d["units"] == {"length": "mm", "angle": "deg"}
    assert list(d["errors"]) == list(parameter_names())
    assert math.isclose(d["errors"]["db_11"], math.degrees(e["db_11"]), rel_tol=1e-15)
    assert d["errors"]["dl_11"] == e["dl_11"]
    back = read_model(p)
    assert back.machine == model.machine
    assert back.errors.names == e.names
    # deg <-> rad conversion: equal up to an ulp or two; lengths exactly.
    np.testing.assert_array_max_ulp(back.errors.values, e.values, maxulp=2)
    np.testing.assert_array_equal(back.errors.values[~e.is_angle], e.values[~e.is_angle])
    assert back.calibration == cal
    again = json.loads(model_json(back))
    assert again["machine"] == d["machine"] and again["calibration"] == d["calibration"]


def test_model_without_machine_or_calibration(tmp_path):
    e = random_errors(8)
    d = {"format": "hipcal-model", "version": 1, "errors": e.to_file_dict()}
    p = tmp_path / "m.json"
    p.write_text(json.dumps(d), encoding="utf-8")
    m = read_model(p)
    assert m.machine == default_machine()
    assert m.calibration is None
    assert "calibration" not in Model.nominal().to_dict()


def test_one_platform_model(tmp_path):
    machine = default_machine().with_changes(h=(899.0,))
    model = Model(machine, random_errors(9, n_platforms=1))
    p = tmp_path / "one.json"
    write_model(p, model)
    back = read_model(p)
    assert back.machine.n_platforms == 1 and len(back.errors.names) == 63
    d = json.loads(p.read_text(encoding="utf-8"))
    d["errors"]["dl_21"] = 0.0
    with pytest.raises(InputError, match=r"dl_21.*one-platform"):
        model_from_dict(d, "one.json")


def _model_dict() -> dict:
    return {"format": "hipcal-model", "version": 1,
            "errors": ErrorParameters.zeros().to_file_dict()}


@pytest.mark.parametrize("change, match", [
    (lambda d: d["errors"].pop("dL_11"), r"m\.json.*missing parameter\(s\) dL_11"),
    (lambda d: d["errors"].update(dQ_11=0.0), r"m\.json.*unknown parameter name\(s\) dQ_11"),
    (lambda d: d["errors"].update(dl_12="x"), r"dl_12.*expected a finite number, got 'x'"),
    (lambda d: d["errors"].update(dl_12=None), r"dl_12.*expected a finite number"),
    (lambda d: d["errors"].update(dl_12=True), r"dl_12.*expected a finite number"),
    (lambda d: d["errors"].update(db_12=float("nan")), r"db_12.*finite"),
    (lambda d: d.update(format="hipcal"), r'"format" must be "hipcal-model"'),
    (lambda d: d.pop("format"), r'"format" must be "hipcal-model"'),
    (lambda d: d.update(version=2), r'unsupported "version" 2'),
    (lambda d: d.update(units={"length": "m", "angle": "deg"}), r'"units" must be'),
    (lambda d: d.update(extra=1), r"unknown field\(s\) extra"),
    (lambda d: d.pop("errors"), r'missing "errors"'),
    (lambda d: d.update(errors=[0.0] * 123), r'"errors" must be an object'),
    (lambda d: d.update(calibration=[1]), r'"calibration" must be an object'),
    (lambda d: d.update(machine={"geometry": {"l_mm": -1.0}}), r"m\.json.*l_mm.*positive"),
])
def test_model_errors(tmp_path, change, match):
    d = _model_dict()
    change(d)
    with pytest.raises(InputError, match=match):
        model_from_dict(d, "m.json")
    p = tmp_path / "m.json"
    p.write_text(json.dumps(d), encoding="utf-8")
    with pytest.raises(InputError, match=re.escape(str(p))):
        read_model(p)


def test_model_not_an_object():
    with pytest.raises(InputError, match=r"m\.json.*JSON object"):
        model_from_dict([1, 2], "m.json")


def test_invalid_json_names_the_file(tmp_path):
    p = tmp_path / "broken.json"
    p.write_text('{"format": "hipcal-model", "version": 1,', encoding="utf-8")
    with pytest.raises(InputError, match=re.escape(str(p)) + r".*not valid JSON.*line 1") as ei:
        read_model(p)
    assert ei.value.file == str(p)
    missing = tmp_path / "nope.json"
    with pytest.raises(InputError, match=re.escape(str(missing)) + r".*no such file"):
        read_model(missing)


def test_all_zero_model_is_the_nominal_machine(tmp_path):
    machine = default_machine()
    att = random_attitudes(50, seed=13)
    p = tmp_path / "zero.json"
    write_model(p, Model.nominal())
    model = read_model(p)
    assert (model.errors.values == 0).all() and model.machine == machine
    for platform in (1, 2):
        a = inverse_kinematics(machine, model.errors, att, platform=platform)
        b = inverse_kinematics(machine, None, att, platform=platform)
        np.testing.assert_array_equal(a.modules, b.modules)
        np.testing.assert_array_equal(a.q, b.q)
        fa = forward_kinematics(machine, model.errors, a.modules, platform=platform)
        fb = forward_kinematics(machine, None, a.modules, platform=platform)
        np.testing.assert_array_equal(fa.attitudes, fb.attitudes)
    # and a non-zero model is not
    e = random_errors(14)
    assert np.abs(inverse_kinematics(machine, e, att).modules
                  - inverse_kinematics(machine, None, att).modules).max() > 0.1
