"""The machine: SPEC §2 defaults, TOML I/O (§10.1) and validation."""

from __future__ import annotations

import math
import re
import tomllib

import pytest

from hipcal.errors import InputError
from hipcal.machine import (
    Limits,
    Machine,
    default_machine,
    machine_from_dict,
    machine_to_toml,
    read_machine,
    write_machine,
)
from hipcal.names import parameter_names


def test_default_machine_is_spec_table_ii():
    m = default_machine()
    assert (m.l, m.ra, m.rb) == (328.0, 144.0, 265.0)
    assert m.h == (899.0, 490.0) and m.n_platforms == 2
    assert [round(math.degrees(b), 12) for b in m.beta_o] == [-60.0, 60.0, 180.0]
    # alpha_o = beta_o + 30 deg (SPEC §2)
    assert [round(math.degrees(a), 12) for a in m.alpha_o] == [-30.0, 90.0, 210.0]
    for a, b in zip(m.alpha_o, m.beta_o, strict=True):
        assert math.isclose(a - b, math.radians(30.0), abs_tol=1e-15)
    assert m.slider_spacing == 409.0 and m.slider_below is True
    assert math.isclose(m.s_joint_limit, math.radians(30.0), rel_tol=1e-15)
    assert m.slider_offset(1) == 0.0 and m.slider_offset(2) == 409.0
    # Bundled file and dataclass defaults agree.
    assert m == Machine()
    # Platform 2 is s below platform 1, so both sliders of a module read the same
    # displacement at the home pose (L_2i = L_1i - s).
    assert math.isclose(m.h[0] - m.h[1], m.slider_spacing)


def test_machine_is_immutable():
    m = default_machine()
    with pytest.raises(AttributeError):
        m.l = 300.0  # type: ignore[misc]
    m2 = m.with_changes(l=330.0)
    assert m2.l == 330.0 and m.l == 328.0


def _round_trip(m: Machine) -> Machine:
    return machine_from_dict(tomllib.loads(machine_to_toml(m)))


def test_toml_round_trip_default():
    m = default_machine()
    assert _round_trip(m) == m
    text = machine_to_toml(m)
    assert "beta_o_deg = [-60.0, 60.0, 180.0]" in text  # degrees without float noise


def test_toml_round_trip_every_field():
    m = default_machine().with_changes(
        l=330.5, ra=150.25, rb=270.0, h=(900.0, 480.0),
        beta_o=tuple(math.radians(x) for x in (-61.5, 59.25, 180.125)),
        alpha_o=tuple(math.radians(x) for x in (-29.0, 91.0, 211.0)),
        slider_spacing=420.0, slider_below=True, s_joint_limit=math.radians(28.0),
        prior_length=0.25, prior_angle=math.radians(0.5),
        prior_overrides={"dl_11": 0.1, "db_12": math.radians(0.05), "dd_1": math.radians(0.3)},
        limits=Limits(stroke_mm=(400.0, 850.0), velocity_mm_s=200.0,
                      acceleration_mm_s2=5000.0, u_joint_limit_deg=40.0,
                      socket_axes=((0.0, 0.0, 1.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
                      min_condition_inverse=0.05))
    back = _round_trip(m)
    assert back == m
    assert back.prior_overrides == m.prior_overrides
    assert back.limits == m.limits


def test_toml_round_trip_prior_angles():
    # Prior angles are written in degrees like the geometry angles and must come back
    # equal. BUG (reported): Machine.to_dict writes math.degrees(prior_angle) without the
    # rounding _deg applies to geometry angles, so 0.041 deg is written as
    # 0.04100000000000001 and reads back one ulp off.
    d = default_machine().to_dict()
    d["priors"]["angle_deg"] = 0.041
    d["priors"]["overrides"] = {"db_11": 0.041}
    m = machine_from_dict(d)
    assert _round_trip(m) == m


def test_toml_round_trip_one_platform():
    m = default_machine().with_changes(h=(899.0,))
    assert _round_trip(m) == m


def test_write_and_read_machine(tmp_path):
    m = default_machine().with_changes(l=331.0, h=(910.0, 501.0))
    p = tmp_path / "m.toml"
    write_machine(p, m)
    assert read_machine(p) == m
    assert read_machine(str(p)) == m


def test_missing_keys_take_defaults():
    m = machine_from_dict({"geometry": {"l_mm": 330.0}})
    assert m.l == 330.0 and m.ra == 144.0 and m.h == (899.0, 490.0)
    assert machine_from_dict({}) == default_machine()


def _bad(d: dict, match: str) -> None:
    with pytest.raises(InputError, match=match):
        machine_from_dict(d, "m.toml")


def test_validation_negative_length():
    _bad({"geometry": {"l_mm": -1.0}}, r"m\.toml.*l_mm.*positive length")
    _bad({"geometry": {"ra_mm": 0.0}}, r"ra_mm.*positive length")
    _bad({"geometry": {"rb_mm": float("nan")}}, r"rb_mm.*positive length")
    _bad({"geometry": {"slider_spacing_mm": -409.0}}, r"slider_spacing_mm.*positive")


def test_validation_wrong_list_length():
    _bad({"geometry": {"beta_o_deg": [-60.0, 60.0]}},
         r"\[geometry\] beta_o_deg.*expected 3 entries, got 2")
    _bad({"geometry": {"alpha_o_deg": [0.0, 1.0, 2.0, 3.0]}},
         r"alpha_o_deg.*expected 3 entries, got 4")
    _bad({"geometry": {"h_mm": []}}, r"h_mm.*one or two entries")
    _bad({"geometry": {"h_mm": [900.0, 700.0, 500.0]}}, r"h_mm.*one or two entries")
    _bad({"limits": {"stroke_mm": [450.0]}}, r"stroke_mm.*expected 2 entries")


def test_validation_unknown_key_and_table():
    _bad({"geometry": {"lever_mm": 328.0}}, r"unknown key\(s\) lever_mm in \[geometry\]")
    _bad({"priors": {"length": 0.5}}, r"unknown key\(s\) length in \[priors\]")
    _bad({"limits": {"speed": 1.0}}, r"unknown key\(s\) speed in \[limits\]")
    _bad({"geometri": {}}, r"unknown table\(s\) geometri")
    _bad({"geometry": 5}, r"\[geometry\] must be a table")


def test_validation_non_number():
    _bad({"geometry": {"l_mm": "abc"}}, r"\[geometry\] l_mm.*expected a number, got 'abc'")
    _bad({"geometry": {"l_mm": True}}, r"\[geometry\] l_mm.*expected a number")
    _bad({"geometry": {"h_mm": [899.0, "x"]}}, r"\[geometry\] h_mm.*list of numbers")
    _bad({"geometry": {"slider_below": 1}}, r"slider_below.*true or false")
    _bad({"priors": {"angle_deg": "0.2"}}, r"\[priors\] angle_deg.*expected a number")


def test_validation_geometry():
    _bad({"geometry": {"l_mm": 100.0}}, r"home pose unreachable: leg 11")
    _bad({"geometry": {"h_mm": [490.0, 899.0]}}, r"upper platform")
    _bad({"geometry": {"s_joint_limit_deg": 95.0}}, r"s_joint_limit_deg")
    _bad({"geometry": {"beta_o_deg": [float("inf"), 60.0, 180.0]}}, r"beta_o_deg.*finite")
    _bad({"limits": {"stroke_mm": [800.0, 450.0]}}, r"stroke_mm.*min < max")
    _bad({"priors": {"length_mm": 0.0}}, r"\[priors\] length_mm.*positive")
    _bad({"priors": {"overrides": {"dQ_11": 0.1}}}, r"unknown parameter name 'dQ_11'")
    _bad({"priors": {"overrides": {"dl_11": -0.1}}}, r"dl_11.*positive")
    _bad({"geometry": {"h_mm": [899.0]}, "priors": {"overrides": {"dl_21": 0.1}}},
         r"dl_21 do not exist on a 1-platform machine")


def test_one_platform_machine_is_valid():
    m = machine_from_dict({"geometry": {"h_mm": [899.0]}})
    assert m.n_platforms == 1 and m.h == (899.0,)
    names = parameter_names(m.n_platforms)
    assert len(names) == 63
    assert names[:19] == tuple(f"{p}_11" for p in (
        "dL", "dl", "dra_x", "dra_y", "dra_z", "drb_x", "drb_y", "drb_z", "db",
        "da1", "da2", "da3", "da4", "da5", "dal1", "dal2", "dal3", "dal4", "dal5"))
    assert names[57:] == ("dX_o1", "dY_o1", "dZ_o1", "dd_1", "dd_2", "dd_3")


def test_read_machine_malformed_toml_names_file(tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("[geometry]\nl_mm = = 3\n", encoding="utf-8")
    with pytest.raises(InputError, match=re.escape(str(p)) + r".*not valid TOML") as ei:
        read_machine(p)
    assert ei.value.file == str(p)


def test_read_machine_errors_name_file(tmp_path):
    missing = tmp_path / "nope.toml"
    with pytest.raises(InputError, match=re.escape(str(missing)) + r".*no such file"):
        read_machine(missing)
    p = tmp_path / "bad.toml"
    p.write_text("[geometry]\nl_mm = -5.0\n", encoding="utf-8")
    with pytest.raises(InputError, match=re.escape(str(p)) + r".*l_mm.*positive"):
        read_machine(p)
    p.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(InputError, match=re.escape(str(p))):
        read_machine(p)
