"""The machine: nominal geometry of a 2(3HUS+S) simulator, TOML in and out (SPEC §2, §10.1).

A :class:`Machine` is immutable. Algorithms take it together with an error
vector (:mod:`hipcal.params`) and never modify it.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path

import numpy as np

from hipcal.csvio import atomic_write_text, read_text_file
from hipcal.errors import InputError
from hipcal.names import ALL_NAMES, is_angle_name, parameter_names

__all__ = ["Machine", "Limits", "default_machine", "read_machine", "write_machine",
           "machine_from_dict", "machine_or_default", "LENGTH_RANGE_MM", "PRIOR_RANGE",
           "MIN_AZIMUTH_SEPARATION_DEG", "MIN_RADIUS_FRACTION"]

#: Lengths (l, ra, rb, s, heights) a machine file may give, mm: a hip simulator is
#: built of parts between a millimetre and 100 m; outside that a number is a typo.
LENGTH_RANGE_MM = (1.0, 1e5)
#: ra and rb at least this fraction of the lever: smaller radii put the joints of the
#: three legs together on the Z axis (a degenerate machine).
MIN_RADIUS_FRACTION = 0.05
#: Smallest angle between two module (or S-joint) azimuths, deg: closer modules are
#: colinear and leave rotations unconstrained.
MIN_AZIMUTH_SEPARATION_DEG = 10.0
#: Prior standard deviations accepted, mm or deg (positive, not denormal).
PRIOR_RANGE = (1e-9, 1e3)


@dataclass(frozen=True)
class Limits:
    """Motion limits used by trajectory checks and pose planning (all optional but the stroke).

    Attributes
    ----------
    stroke_mm : tuple of float
        Allowed module displacement range (min, max) in mm (platform-1 slider positions).
    velocity_mm_s, acceleration_mm_s2 : float or None
        Module speed and acceleration limits; ``None`` means not checked.
    u_joint_limit_deg : float or None
        Allowable deflection of each U-joint axis from its mid position.
    socket_axes : tuple of 3-tuples or None
        Platform-fixed socket axis of each S joint (unit vectors, platform frame),
        ``None`` = the leg direction at the mean attitude of the ``iso14242-paper`` gait.
    min_condition_inverse : float
        Smallest allowed reciprocal condition number of dL/dtheta.
    """

    stroke_mm: tuple[float, float] = (450.0, 800.0)
    velocity_mm_s: float | None = None
    acceleration_mm_s2: float | None = None
    u_joint_limit_deg: float | None = None
    socket_axes: tuple[tuple[float, float, float], ...] | None = None
    min_condition_inverse: float = 0.02


@dataclass(frozen=True)
class Machine:
    """Nominal geometry of the simulator (SPEC §2). Lengths in mm, angles in rad.

    Attributes
    ----------
    l : float
        Lever length (U centre to S centre), mm.
    ra : float
        Radius of the S joints on each platform, mm.
    rb : float
        Distance of the U-joint centres from the Z axis, mm.
    h : tuple of float
        Height of each platform centre, mm; one entry per platform (1 or 2).
    beta_o : tuple of 3 float
        Module azimuths, rad.
    alpha_o : tuple of 3 float
        S-joint azimuths in the platform frame, rad.
    slider_spacing : float
        Distance s between the two sliders of a module, mm (L_2i = L_1i - s).
    slider_below : bool
        Each U joint is below its platform's S joints.
    s_joint_limit : float
        Allowable S-joint rotation, rad.
    prior_length : float
        Prior std of length errors, mm (SPEC §7.4).
    prior_angle : float
        Prior std of angle errors, rad.
    prior_overrides : dict
        Per-parameter prior std (mm or rad), keyed by parameter name.
    limits : Limits
        Motion limits.
    adjustable_sliders : bool
        The platform-2 slider of each module can be moved along its module (a shim or
        a new clamp position; ``hipcal adjust``). TOML ``[geometry] adjustable_sliders``,
        default true; written to files only when false.
    """

    l: float = 328.0
    ra: float = 144.0
    rb: float = 265.0
    h: tuple[float, ...] = (899.0, 490.0)
    beta_o: tuple[float, float, float] = tuple(np.deg2rad([-60.0, 60.0, 180.0]))
    alpha_o: tuple[float, float, float] = tuple(np.deg2rad([-30.0, 90.0, 210.0]))
    slider_spacing: float = 409.0
    slider_below: bool = True
    s_joint_limit: float = math.radians(30.0)
    prior_length: float = 0.5
    prior_angle: float = math.radians(0.2)
    prior_overrides: dict[str, float] = field(default_factory=dict, hash=False, compare=True)
    limits: Limits = field(default_factory=Limits)
    adjustable_sliders: bool = True

    @property
    def n_platforms(self) -> int:
        return len(self.h)

    def slider_offset(self, platform: int) -> float:
        """Module displacement minus slider position for ``platform`` (1-based), mm."""
        return 0.0 if platform == 1 else self.slider_spacing

    def with_changes(self, **changes: object) -> Machine:
        """A copy with some fields changed, validated."""
        m = replace(self, **changes)
        m.validate()
        return m

    def validate(self, source: str | None = None) -> None:
        """Raise :class:`InputError` if the geometry is not a working machine.

        Checks types' values (finite), plausible sizes (lengths within
        :data:`LENGTH_RANGE_MM`, not denormal), a non-degenerate geometry (joint
        circles not collapsed onto the axis, module and S-joint azimuths at least
        :data:`MIN_AZIMUTH_SEPARATION_DEG` apart), priors and limits in range.
        """

        def bad(reason: str, key: str) -> InputError:
            where = key if key.startswith("[") else f"[geometry] {key}"
            return InputError(reason, file=source, key=where)

        lo_len, hi_len = LENGTH_RANGE_MM
        for key, v in (("l_mm", self.l), ("ra_mm", self.ra), ("rb_mm", self.rb),
                       ("slider_spacing_mm", self.slider_spacing)):
            if not (math.isfinite(v) and v > 0):
                raise bad(f"must be a positive length in mm, got {v}", key)
            if not lo_len <= v <= hi_len:
                raise bad(f"must be a positive length in mm between {lo_len:g} and "
                          f"{hi_len:g}, got {v:g}", key)
        for key, v in (("ra_mm", self.ra), ("rb_mm", self.rb)):
            if v < MIN_RADIUS_FRACTION * self.l:
                raise bad(f"{v:g} mm puts the joints (almost) on the Z axis: a degenerate "
                          f"machine; the radius must be at least {MIN_RADIUS_FRACTION:g} of "
                          f"the lever l_mm = {self.l:g} mm", key)
        if self.n_platforms not in (1, 2):
            raise bad(f"needs one or two entries (one per platform), got {self.n_platforms}",
                      "h_mm")
        if not all(math.isfinite(v) and v > 0 for v in self.h):
            raise bad(f"heights must be positive, got {list(self.h)}", "h_mm")
        if not all(lo_len <= v <= hi_len for v in self.h):
            raise bad(f"heights must be between {lo_len:g} and {hi_len:g} mm, got "
                      f"{list(self.h)}", "h_mm")
        if self.n_platforms == 2 and not self.h[0] > self.h[1]:
            raise bad("platform 1 is the upper platform: h_mm[0] must exceed h_mm[1]", "h_mm")
        for key, v, what in (("beta_o_deg", self.beta_o, "modules"),
                             ("alpha_o_deg", self.alpha_o, "S joints")):
            if len(v) != 3:
                raise bad(f"needs 3 angles, got {len(v)}", key)
            if not all(math.isfinite(x) for x in v):
                raise bad(f"angles must be finite, got {[math.degrees(x) for x in v]}", key)
            if not all(abs(x) <= 2 * math.pi for x in v):
                raise bad(f"angles must be within +-360 deg, got "
                          f"{[round(math.degrees(x), 6) for x in v]}", key)
            for i in range(3):
                for k in range(i + 1, 3):
                    gap = abs(math.remainder(v[i] - v[k], 2 * math.pi))
                    if gap < math.radians(MIN_AZIMUTH_SEPARATION_DEG):
                        raise bad(
                            f"{what} {i + 1} and {k + 1} are {math.degrees(gap):.3g} deg apart: "
                            f"a degenerate (colinear) machine; azimuths must be at least "
                            f"{MIN_AZIMUTH_SEPARATION_DEG:g} deg apart", key)
        if not 0 < self.s_joint_limit < math.pi / 2:
            raise bad("must be between 0 and 90 deg", "s_joint_limit_deg")
        lo_p, hi_p = PRIOR_RANGE
        for key, v, unit, scale in (("length_mm", self.prior_length, "mm", 1.0),
                                    ("angle_deg", self.prior_angle, "deg", 180 / math.pi)):
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"prior std must be positive, got {v}", file=source,
                                 key=f"[priors] {key}")
            if not lo_p <= v * scale <= hi_p:
                raise InputError(f"prior std must be between {lo_p:g} and {hi_p:g} {unit}, got "
                                 f"{v * scale:g}", file=source, key=f"[priors] {key}")
        for name, v in self.prior_overrides.items():
            unit, scale = ("deg", 180 / math.pi) if is_angle_name(name) else ("mm", 1.0)
            if not (math.isfinite(v) and lo_p <= v * scale <= hi_p):
                raise InputError(f"prior std must be between {lo_p:g} and {hi_p:g} {unit}, got "
                                 f"{v * scale:g}", file=source, key=f"[priors.overrides] {name}")
        self._validate_limits(source)
        # Home pose reachable: every leg's S joint within one lever length horizontally.
        for j, hj in enumerate(self.h):
            for i in range(3):
                ax = self.ra * math.cos(self.alpha_o[i]) - self.rb * math.cos(self.beta_o[i])
                ay = self.ra * math.sin(self.alpha_o[i]) - self.rb * math.sin(self.beta_o[i])
                if ax * ax + ay * ay >= self.l * self.l:
                    raise InputError(
                        f"home pose unreachable: leg {j + 1}{i + 1} needs a horizontal reach of "
                        f"{math.hypot(ax, ay):.3f} mm, more than the lever length {self.l} mm",
                        file=source)
            del hj

    def _validate_limits(self, source: str | None) -> None:
        lim = self.limits

        def bad(reason: str, key: str) -> InputError:
            return InputError(reason, file=source, key=f"[limits] {key}")

        lo, hi = lim.stroke_mm
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise bad(f"stroke must be [min, max] with min < max, got {[lo, hi]}", "stroke_mm")
        if not (abs(lo) <= LENGTH_RANGE_MM[1] and abs(hi) <= LENGTH_RANGE_MM[1]):
            raise bad(f"stroke ends must be within +-{LENGTH_RANGE_MM[1]:g} mm, got {[lo, hi]}",
                      "stroke_mm")
        for key, v, top in (("velocity_mm_s", lim.velocity_mm_s, 1e7),
                            ("acceleration_mm_s2", lim.acceleration_mm_s2, 1e9),
                            ("u_joint_limit_deg", lim.u_joint_limit_deg, 180.0)):
            if v is not None and not (math.isfinite(v) and 0 < v <= top):
                raise bad(f"must be positive and at most {top:g}, got {v:g}", key)
        c = lim.min_condition_inverse
        if not (math.isfinite(c) and 0 < c < 1):
            raise bad(f"must be a number between 0 and 1 (exclusive), got {c}",
                      "min_condition_inverse")
        if lim.socket_axes is not None:
            axes = lim.socket_axes
            if len(axes) != 3 or not all(len(a) == 3 and all(
                    isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
                    for x in a) for a in axes):
                raise bad(f"expected 3 axes of 3 finite numbers each, got {axes!r}"[:200],
                          "socket_axes")
            if not all(math.hypot(*a) > 1e-9 for a in axes):
                raise bad("socket axes must be non-zero", "socket_axes")

    def to_dict(self) -> dict:
        """The machine as the TOML/JSON structure of SPEC §10.1 (mm, deg)."""
        lim = self.limits
        limits: dict = {"stroke_mm": list(lim.stroke_mm),
                        "min_condition_inverse": lim.min_condition_inverse}
        limits.update({k: getattr(lim, k) for k in ("velocity_mm_s", "acceleration_mm_s2",
                                                     "u_joint_limit_deg")
                       if getattr(lim, k) is not None})       # optional limits: only if set
        if lim.socket_axes is not None:
            limits["socket_axes"] = [list(a) for a in lim.socket_axes]
        priors: dict = {"length_mm": self.prior_length,
                        "angle_deg": _deg(self.prior_angle)}
        if self.prior_overrides:
            priors["overrides"] = {
                k: (_deg(v) if is_angle_name(k) else v)
                for k, v in self.prior_overrides.items()}
        return {
            "geometry": {
                "l_mm": self.l, "ra_mm": self.ra, "rb_mm": self.rb, "h_mm": list(self.h),
                "beta_o_deg": [_deg(a) for a in self.beta_o],
                "alpha_o_deg": [_deg(a) for a in self.alpha_o],
                "slider_spacing_mm": self.slider_spacing, "slider_below": self.slider_below,
                "s_joint_limit_deg": _deg(self.s_joint_limit),
                **({} if self.adjustable_sliders else {"adjustable_sliders": False}),
            },
            "priors": priors,
            "limits": limits,
        }


def _deg(a: float) -> float:
    # Round-trip degrees without 59.99999999999999 noise in files (15 significant digits).
    return float(f"{math.degrees(a):.15g}")


_GEOMETRY_KEYS = {"l_mm", "ra_mm", "rb_mm", "h_mm", "beta_o_deg", "alpha_o_deg",
                  "slider_spacing_mm", "slider_below", "s_joint_limit_deg",
                  "adjustable_sliders"}
_PRIOR_KEYS = {"length_mm", "angle_deg", "overrides"}
_LIMIT_KEYS = {"stroke_mm", "velocity_mm_s", "acceleration_mm_s2", "u_joint_limit_deg",
               "socket_axes", "min_condition_inverse"}


def machine_from_dict(d: dict, source: str | None = None) -> Machine:
    """Build and validate a :class:`Machine` from the SPEC §10.1 structure (mm, deg).

    Missing keys take the bundled default; unknown keys are errors.
    """

    def check_keys(table: object, allowed: set[str], where: str) -> dict:
        if not isinstance(table, dict):
            raise InputError(f"[{where}] must be a table", file=source)
        unknown = sorted(set(table) - allowed)
        if unknown:
            raise InputError(f"unknown key(s) {', '.join(unknown)} in [{where}]; known: "
                             f"{', '.join(sorted(allowed))}", file=source)
        return table

    if not isinstance(d, dict):
        raise InputError("a machine must be a table of [geometry], [priors], [limits]",
                         file=source)
    unknown = sorted(set(d) - {"geometry", "priors", "limits"})
    if unknown:
        raise InputError(f"unknown table(s) {', '.join(unknown)}; known: geometry, priors, "
                         "limits", file=source)
    g = check_keys(d.get("geometry", {}), _GEOMETRY_KEYS, "geometry")
    p = check_keys(d.get("priors", {}), _PRIOR_KEYS, "priors")
    lim = check_keys(d.get("limits", {}), _LIMIT_KEYS, "limits")
    base = Machine()

    def as_float(v: object, where: str, key: str, what: str = "a number") -> float:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise InputError(f"expected {what}, got {_short(v)}", file=source,
                             key=f"[{where}] {key}")
        try:
            return float(v)
        except OverflowError:
            raise InputError(f"the number {_short(v)} is too large", file=source,
                             key=f"[{where}] {key}") from None

    def num(table: dict, key: str, default: float, where: str) -> float:
        return as_float(table.get(key, default), where, key)

    def nums(table: dict, key: str, default: tuple, where: str, n: int | None) -> tuple:
        v = table.get(key, default)
        if not isinstance(v, list | tuple) or not all(
                isinstance(x, int | float) and not isinstance(x, bool) for x in v):
            raise InputError(f"expected a list of numbers, got {_short(v)}", file=source,
                             key=f"[{where}] {key}")
        if n is not None and len(v) != n:
            raise InputError(f"expected {n} entries, got {len(v)}", file=source,
                             key=f"[{where}] {key}")
        return tuple(as_float(x, where, key) for x in v)

    def rad(x: float) -> float:
        return math.radians(x)

    def angles(key: str, default: tuple) -> tuple:
        if key not in g:
            return tuple(default)
        return tuple(rad(x) for x in nums(g, key, (), "geometry", 3))

    below = g.get("slider_below", True)
    if not isinstance(below, bool):
        raise InputError(f"expected true or false, got {below!r}", file=source,
                         key="[geometry] slider_below")
    adjustable = g.get("adjustable_sliders", True)
    if not isinstance(adjustable, bool):
        raise InputError(f"expected true or false, got {adjustable!r}", file=source,
                         key="[geometry] adjustable_sliders")
    overrides_in = p.get("overrides", {})
    if not isinstance(overrides_in, dict):
        raise InputError("[priors.overrides] must be a table of name = std", file=source)
    overrides = {}
    for k, v in overrides_in.items():
        if k not in ALL_NAMES:
            raise InputError(f"unknown parameter name {k!r} in [priors.overrides]", file=source)
        v = num(overrides_in, k, 0.0, "priors.overrides")
        if not v > 0:
            raise InputError(f"prior std must be positive, got {v}", file=source,
                             key=f"[priors.overrides] {k}")
        overrides[k] = rad(v) if is_angle_name(k) else v
    axes = lim.get("socket_axes")
    if axes is not None:
        if not (isinstance(axes, list) and all(isinstance(a, list) and len(a) == 3
                                               for a in axes) and len(axes) == 3):
            raise InputError("expected 3 axes of 3 numbers each", file=source,
                             key="[limits] socket_axes")
        arr = np.array([[as_float(x, "limits", "socket_axes", "3 axes of 3 numbers each")
                         for x in a] for a in axes])
        if not np.isfinite(arr).all():
            raise InputError(f"socket axes must be finite, got {axes!r}", file=source,
                             key="[limits] socket_axes")
        scale = np.abs(arr).max(axis=1)     # per axis, so that 1e300 does not overflow
        if not np.all(scale > 0):
            raise InputError("socket axes must be non-zero", file=source,
                             key="[limits] socket_axes")
        if ((scale > 1e150) | (scale < 1e-150)).any():
            arr = arr / scale[:, None]
        norms = np.linalg.norm(arr, axis=1)
        axes = tuple(tuple(float(x) for x in a / n) for a, n in zip(arr, norms, strict=True))
    optional = {}
    for key in ("velocity_mm_s", "acceleration_mm_s2", "u_joint_limit_deg"):
        if key in lim:
            optional[key] = num(lim, key, 0.0, "limits")
            if not optional[key] > 0:
                raise InputError(f"must be positive, got {optional[key]}", file=source,
                                 key=f"[limits] {key}")
    limits = Limits(
        stroke_mm=nums(lim, "stroke_mm", base.limits.stroke_mm, "limits", 2),
        socket_axes=axes,
        min_condition_inverse=num(lim, "min_condition_inverse",
                                  base.limits.min_condition_inverse, "limits"),
        **optional,
    )
    m = Machine(
        l=num(g, "l_mm", base.l, "geometry"),
        ra=num(g, "ra_mm", base.ra, "geometry"),
        rb=num(g, "rb_mm", base.rb, "geometry"),
        h=nums(g, "h_mm", base.h, "geometry", None),
        beta_o=angles("beta_o_deg", base.beta_o),
        alpha_o=angles("alpha_o_deg", base.alpha_o),
        slider_spacing=num(g, "slider_spacing_mm", base.slider_spacing, "geometry"),
        slider_below=below,
        s_joint_limit=(rad(num(g, "s_joint_limit_deg", 0.0, "geometry"))
                       if "s_joint_limit_deg" in g else base.s_joint_limit),
        prior_length=num(p, "length_mm", base.prior_length, "priors"),
        prior_angle=(rad(num(p, "angle_deg", 0.0, "priors")) if "angle_deg" in p
                     else base.prior_angle),
        prior_overrides=overrides,
        limits=limits,
        adjustable_sliders=adjustable,
    )
    m.validate(source)
    bad = [k for k in overrides if k not in _names_for(m)]
    if bad:
        raise InputError(f"parameter(s) {', '.join(bad)} do not exist on a "
                         f"{m.n_platforms}-platform machine", file=source)
    return m


def _short(v: object) -> str:
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def _names_for(m: Machine) -> tuple[str, ...]:
    return parameter_names(m.n_platforms)


def default_machine() -> Machine:
    """The bundled nominal machine of SPEC §2 (Table II)."""
    text = resources.files("hipcal").joinpath("examples/machine.toml").read_text("utf-8")
    return machine_from_dict(tomllib.loads(text), "examples/machine.toml")


def read_machine(path: str | Path) -> Machine:
    """Read and validate a machine TOML file (SPEC §10.1); a UTF-8 byte-order mark is
    accepted."""
    text = read_text_file(path)
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"not valid TOML: {exc}", file=str(path)) from None
    except ValueError as exc:        # e.g. an integer of more than 4300 digits
        raise InputError(f"not usable TOML: {exc}", file=str(path)) from None
    except RecursionError:
        raise InputError("not usable TOML: nested too deeply", file=str(path)) from None
    return machine_from_dict(d, str(path))


def machine_or_default(path: str | Path | None) -> Machine:
    """The machine file at ``path``, or the bundled default machine for None."""
    return read_machine(path) if path is not None else default_machine()


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(type(v))


def machine_to_toml(m: Machine) -> str:
    """The machine as TOML text (SPEC §10.1)."""
    lines = ["# hipcal machine file (docs/formats.md): lengths in mm, angles in degrees"]
    d = m.to_dict()
    for table in ("geometry", "priors", "limits"):
        lines.append(f"\n[{table}]")
        sub = {k: v for k, v in d[table].items() if not isinstance(v, dict)}
        lines += [f"{k} = {_toml_value(v)}" for k, v in sub.items()]
        for k, v in d[table].items():
            if isinstance(v, dict):
                lines.append(f"\n[{table}.{k}]")
                lines += [f"{kk} = {_toml_value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


def write_machine(path: str | Path, m: Machine) -> None:
    """Write the machine as TOML (atomic)."""
    atomic_write_text(path, machine_to_toml(m))
