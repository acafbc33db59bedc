"""Validation of the machine TOML and the model JSON (issue 10): each bad input a named
test, each message naming the file and the key."""

from __future__ import annotations

import json
import math
import re

import pytest

from hipcal.errors import InputError
from hipcal.jsonio import dumps_strict, loads_checked
from hipcal.machine import default_machine, machine_from_dict, read_machine
from hipcal.model import Model, model_json, read_model
from hipcal.params import ErrorParameters


def _refused_by(reader, path, text: str, fragments: tuple[str, ...]) -> InputError:
    """Write ``text`` to ``path`` and read it: it must fail, the message starting with
    the file name and matching every fragment (regular expressions)."""
    path.write_text(text, encoding="utf-8")
    with pytest.raises(InputError) as ei:
        reader(path)
    msg = ei.value.message
    assert msg.startswith(str(path)), msg
    for f in fragments:
        assert re.search(f, msg), (f, msg)
    return ei.value


def _refused(tmp_path, toml: str, *fragments: str) -> InputError:
    """A machine file that must be refused."""
    return _refused_by(read_machine, tmp_path / "m.toml", toml, fragments)


# ----------------------------------------------------------------------------------------
# machine TOML


def test_machine_ra_denormal_is_refused(tmp_path):
    _refused(tmp_path, "[geometry]\nra_mm = 1e-9\n", r"\[geometry\] ra_mm", "between 1 and")


def test_machine_length_1e300_is_refused(tmp_path):
    _refused(tmp_path, "[geometry]\nl_mm = 1e300\n", r"\[geometry\] l_mm", "1e\\+300")


def test_machine_huge_integer_is_refused(tmp_path):
    _refused(tmp_path, f"[geometry]\nl_mm = {10 ** 400}\n", r"\[geometry\] l_mm", "too large")
    _refused(tmp_path, "[geometry]\nl_mm = " + "9" * 5000 + "\n", "not usable TOML")


def test_machine_inf_and_nan_are_refused(tmp_path):
    _refused(tmp_path, "[geometry]\nrb_mm = inf\n", r"rb_mm", "positive length")
    _refused(tmp_path, "[geometry]\nh_mm = [nan, 490.0]\n", r"h_mm", "positive")
    _refused(tmp_path, "[priors]\nlength_mm = inf\n", r"\[priors\] length_mm")


def test_machine_bool_where_a_number_is_expected(tmp_path):
    _refused(tmp_path, "[geometry]\nl_mm = true\n", r"\[geometry\] l_mm", "expected a number")
    _refused(tmp_path, "[limits]\nmin_condition_inverse = false\n",
             r"\[limits\] min_condition_inverse", "expected a number")


@pytest.mark.parametrize("value", ["-0.1", "0", "nan", "1", "2", "inf"])
def test_machine_min_condition_inverse_outside_0_1(tmp_path, value):
    _refused(tmp_path, f"[limits]\nmin_condition_inverse = {value}\n",
             r"\[limits\] min_condition_inverse", "between 0 and 1")


def test_machine_socket_axes_as_strings_are_refused(tmp_path):
    _refused(tmp_path, '[limits]\nsocket_axes = [["0", "0", "1"], [0, 0, 1], [0, 0, 1]]\n',
             r"\[limits\] socket_axes", "expected 3 axes of 3 numbers")


def test_machine_socket_axes_with_inf_are_refused(tmp_path):
    _refused(tmp_path, "[limits]\nsocket_axes = [[0, 0, inf], [0, 0, 1], [0, 0, 1]]\n",
             r"\[limits\] socket_axes", "finite")
    _refused(tmp_path, "[limits]\nsocket_axes = [[0, 0, 0], [0, 0, 1], [0, 0, 1]]\n",
             r"\[limits\] socket_axes", "non-zero")


def test_machine_socket_axes_huge_but_finite_are_normalised(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text("[limits]\nsocket_axes = [[0, 0, 1e300], [0, 1e300, 1e300], [0, 0, 1]]\n")
    axes = read_machine(p).limits.socket_axes
    assert axes[0] == (0.0, 0.0, 1.0)
    assert math.isclose(axes[1][1], math.sqrt(0.5))


def test_machine_all_joints_at_one_point_is_refused(tmp_path):
    _refused(tmp_path, "[geometry]\nra_mm = 1.0\nrb_mm = 1.0\n", r"ra_mm", "degenerate")


def test_machine_rb_tiny_puts_u_joints_on_the_axis(tmp_path):
    _refused(tmp_path, "[geometry]\nrb_mm = 2.0\n", r"\[geometry\] rb_mm", "on the Z axis")


@pytest.mark.parametrize("azimuths", ["[0.0, 0.0, 180.0]", "[-60.0, 300.0, 180.0]",
                                      "[10.0, 15.0, 200.0]"])
def test_machine_colinear_modules_are_refused(tmp_path, azimuths):
    _refused(tmp_path, f"[geometry]\nbeta_o_deg = {azimuths}\nalpha_o_deg = [30.0, 120.0, 250.0]"
             "\n", r"\[geometry\] beta_o_deg", "colinear")


def test_machine_s_joints_at_one_azimuth_are_refused(tmp_path):
    _refused(tmp_path, "[geometry]\nalpha_o_deg = [90.0, 90.0, 210.0]\n",
             r"\[geometry\] alpha_o_deg", "degenerate")


def test_machine_huge_angle_is_refused(tmp_path):
    _refused(tmp_path, "[geometry]\nbeta_o_deg = [-60.0, 60.0, 1e300]\n", r"beta_o_deg",
             "360")


def test_machine_prior_denormal_is_refused(tmp_path):
    _refused(tmp_path, "[priors]\nlength_mm = 1e-300\n", r"\[priors\] length_mm", "between")
    _refused(tmp_path, "[priors.overrides]\ndl_11 = 1e-300\n", r"\[priors.overrides\] dl_11")


def test_machine_limits_out_of_range(tmp_path):
    _refused(tmp_path, "[limits]\nvelocity_mm_s = 1e300\n", r"\[limits\] velocity_mm_s")
    _refused(tmp_path, "[limits]\nstroke_mm = [-1e300, 800.0]\n", r"\[limits\] stroke_mm")


def test_machine_with_a_utf8_bom_is_accepted(tmp_path):
    p = tmp_path / "m.toml"
    p.write_bytes(b"\xef\xbb\xbf" + b"[geometry]\nl_mm = 330.0\n")
    assert read_machine(p).l == 330.0


def test_machine_not_a_table():
    with pytest.raises(InputError, match="m.toml: a machine must be a table"):
        machine_from_dict([1, 2], "m.toml")      # type: ignore[arg-type]


# ----------------------------------------------------------------------------------------
# model JSON


def _model(**changes) -> dict:
    d = Model.nominal().to_dict()
    d.update(changes)
    return d


def _model_refused(tmp_path, text: str, *fragments: str) -> None:
    """A model file that must be refused."""
    _refused_by(read_model, tmp_path / "m.json", text, fragments)


def test_model_version_true_is_refused(tmp_path):
    _model_refused(tmp_path, json.dumps(_model(version=True)), r'unsupported "version" True')


def test_model_machine_null_or_list_is_refused(tmp_path):
    _model_refused(tmp_path, json.dumps(_model(machine=None)), r'"machine" must be an object',
                   "null")
    _model_refused(tmp_path, json.dumps(_model(machine=[1, 2])), r'"machine".*a list')


def test_model_deep_nesting_is_refused(tmp_path):
    deep = "[" * 100_000 + "]" * 100_000
    _model_refused(tmp_path, '{"format": "hipcal-model", "version": 1, "machine": ' + deep + "}",
                   "nested deeper")
    nested: list = []
    for _ in range(100):
        nested = [nested]
    _model_refused(tmp_path, json.dumps(_model(calibration={"a": nested})), "nested deeper")


def test_model_huge_integer_is_refused(tmp_path):
    text = json.dumps(_model()).replace('"dl_11": 0.0', '"dl_11": ' + "9" * 5000)
    _model_refused(tmp_path, text, "5000 digits")


def test_model_number_out_of_range_is_refused(tmp_path):
    text = json.dumps(_model()).replace('"dl_11": 0.0', '"dl_11": 1e400')
    _model_refused(tmp_path, text, "out of range")


def test_model_nan_token_in_errors_is_refused(tmp_path):
    text = json.dumps(_model()).replace('"dl_11": 0.0', '"dl_11": NaN')
    _model_refused(tmp_path, text, r"column 'dl_11'", "finite number, got NaN")


def test_model_nan_token_in_provenance_reads_as_absent(tmp_path):
    p = tmp_path / "old.json"
    p.write_text(json.dumps(_model(calibration={"rms": float("nan"), "n": 3})))
    assert "NaN" in p.read_text()
    m = read_model(p)
    assert m.calibration == {"rms": None, "n": 3}


def test_model_duplicate_key_is_refused(tmp_path):
    text = json.dumps(_model()).replace('"dl_11": 0.0', '"dl_11": 0.0, "dl_11": 1.0')
    _model_refused(tmp_path, text, "duplicate key 'dl_11'")


@pytest.mark.parametrize("value", [-328.0, -400.0, 50.0])
def test_model_lever_error_larger_than_a_fraction_of_the_lever(tmp_path, value):
    d = _model()
    d["errors"]["dl_11"] = value
    _model_refused(tmp_path, json.dumps(d), r"column 'dl_11'", "not a small error",
                   r"14.4 mm")


def test_model_angle_error_too_large(tmp_path):
    d = _model()
    d["errors"]["db_12"] = 45.0
    _model_refused(tmp_path, json.dumps(d), r"column 'db_12'", "not a small error", "deg")


def test_model_machine_with_nan_limits_is_refused(tmp_path):
    d = _model()
    d["machine"]["limits"]["min_condition_inverse"] = float("nan")
    _model_refused(tmp_path, json.dumps(d), r"\[limits\] min_condition_inverse")


def test_model_with_a_bom_is_accepted(tmp_path):
    p = tmp_path / "m.json"
    p.write_bytes(b"\xef\xbb\xbf" + json.dumps(_model()).encode())
    assert read_model(p) == Model.nominal()


def test_model_not_an_object_says_what_it_got(tmp_path):
    _model_refused(tmp_path, "null", "expected a JSON object, got null")


# ----------------------------------------------------------------------------------------
# strict JSON out


def _strict(text: str) -> object:
    def refuse(token: str) -> None:
        raise ValueError(f"non-standard JSON token {token}")

    return json.loads(text, parse_constant=refuse)


def test_dumps_strict_maps_non_finite_to_null():
    import numpy as np

    obj = {"a": float("nan"), "b": [1.0, float("inf"), -float("inf")], "c": np.float64("nan"),
           "d": np.arange(3), "e": np.int64(4), "f": np.bool_(True), "g": (1, 2)}
    text = dumps_strict(obj)
    assert _strict(text) == {"a": None, "b": [1.0, None, None], "c": None, "d": [0, 1, 2],
                             "e": 4, "f": True, "g": [1, 2]}
    with pytest.raises(TypeError):
        dumps_strict({"x": object()})


def test_model_json_is_strict_and_unchanged_for_finite_values():
    model = Model(default_machine(), ErrorParameters.zeros(2).replace(dl_11=0.25),
                  calibration={"rms_deg": float("nan"), "rank": 120, "per": [float("inf"), 1.5]})
    text = model_json(model)
    d = _strict(text)
    assert d["calibration"] == {"rms_deg": None, "rank": 120, "per": [None, 1.5]}
    finite = Model(default_machine(), ErrorParameters.zeros(2).replace(dl_11=0.25))
    assert model_json(finite) == json.dumps(finite.to_dict(), indent=2) + "\n"


def test_loads_checked_reports_line_and_column():
    with pytest.raises(InputError, match=r"x.json: not valid JSON: .* line 2, column 1"):
        loads_checked('{"a": 1,\n}', "x.json")
