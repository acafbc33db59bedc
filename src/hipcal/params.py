"""The named geometric error vector (SPEC §4) and its priors (SPEC §7.4).

Values are held in mm and rad; files use mm and deg. Names and their order
live in :mod:`hipcal.names`; the model file (machine plus errors) in
:mod:`hipcal.model`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hipcal.errors import InputError
from hipcal.machine import Machine
from hipcal.names import ALL_NAMES, LEG_PARAMETERS, is_angle_name, parameter_names

__all__ = ["ErrorParameters", "prior_std", "check_error_sizes", "MAX_LENGTH_ERROR_FRACTION",
           "MAX_ANGLE_ERROR_DEG", "KINEMATICS_LENGTH_FRACTION", "KINEMATICS_ANGLE_DEG"]

#: Largest length error accepted in a file, as a fraction of the machine's shortest
#: length (lever, radii): errors are small corrections (SPEC §4), and a lever error of
#: the lever's size puts joints on top of each other.
MAX_LENGTH_ERROR_FRACTION = 0.1
#: Largest angle error accepted in a file, deg.
MAX_ANGLE_ERROR_DEG = 5.0
#: Bounds of the kinematics entry points (:func:`hipcal.kinematics.check_errors`): an
#: error that puts joints on top of each other (a lever error of half the lever) is
#: refused; an estimate somewhat beyond the file bounds is computed with.
KINEMATICS_LENGTH_FRACTION = 0.5
KINEMATICS_ANGLE_DEG = 30.0

def prior_std(machine: Machine, names: tuple[str, ...] | None = None) -> np.ndarray:
    """Prior standard deviation of each parameter (mm or rad), SPEC §7.4."""
    names = names or parameter_names(machine.n_platforms)
    return np.array([machine.prior_overrides.get(
        n, machine.prior_angle if is_angle_name(n) else machine.prior_length) for n in names])


def check_error_sizes(machine: Machine, errors: ErrorParameters,
                      source: str | None = None, *,
                      length_fraction: float = MAX_LENGTH_ERROR_FRACTION,
                      angle_deg: float = MAX_ANGLE_ERROR_DEG) -> None:
    """Raise :class:`InputError` for an error value too large to be an error.

    Length errors must stay within :data:`MAX_LENGTH_ERROR_FRACTION` of the shortest
    of the lever l, ra and rb (14.4 mm for the bundled machine), angle errors within
    :data:`MAX_ANGLE_ERROR_DEG`: beyond that the linearised error model (SPEC §4)
    means nothing and lengths can reach zero (``dl_11 = -328``).

    Parameters
    ----------
    machine : Machine
    errors : ErrorParameters
        Values in mm and rad.
    source : str, optional
        File the errors came from, for the message.
    length_fraction, angle_deg : float
        The bounds; the kinematics functions use the looser
        :data:`KINEMATICS_LENGTH_FRACTION` and :data:`KINEMATICS_ANGLE_DEG`, since an
        estimate may legitimately exceed the file bounds (the verdict judges it).
    """
    shortest = min((machine.l, "lever l_mm"), (machine.ra, "ra_mm"), (machine.rb, "rb_mm"))
    bound = length_fraction * shortest[0]
    angle_bound = math.radians(angle_deg)
    for n, v in zip(errors.names, errors.values, strict=True):
        if is_angle_name(n):
            if not abs(v) <= angle_bound:
                raise InputError(
                    f"{math.degrees(v):g} deg is not a small error: angle errors must be "
                    f"within +-{angle_deg:g} deg", file=source, column=n)
        elif not abs(v) <= bound:
            raise InputError(
                f"{v:g} mm is not a small error: length errors must be within +-{bound:g} mm "
                f"({length_fraction:g} of the machine's {shortest[1]} "
                f"{shortest[0]:g} mm)", file=source, column=n)


@dataclass(frozen=True, eq=False)
class ErrorParameters:
    """A named error vector (SPEC §4): values in mm and rad.

    Attributes
    ----------
    names : tuple of str
        Parameter names in SPEC order (123 for two platforms, 63 for one).
    values : ndarray, shape (P,)
        Values in mm (lengths) and rad (angles). Read-only.
    """

    names: tuple[str, ...]
    values: np.ndarray = field(repr=False)

    def __post_init__(self) -> None:
        v = np.array(self.values, dtype=float)
        if v.shape != (len(self.names),):
            raise ValueError(f"expected {len(self.names)} values, got shape {v.shape}")
        v.setflags(write=False)
        object.__setattr__(self, "values", v)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ErrorParameters):
            return NotImplemented
        return self.names == other.names and bool(np.array_equal(self.values, other.values))

    def __hash__(self) -> int:
        return hash((self.names, self.values.tobytes()))

    @classmethod
    def zeros(cls, n_platforms: int = 2) -> ErrorParameters:
        names = parameter_names(n_platforms)
        return cls(names, np.zeros(len(names)))

    @classmethod
    def from_array(cls, values: np.ndarray, n_platforms: int = 2) -> ErrorParameters:
        return cls(parameter_names(n_platforms), values)

    @classmethod
    def from_file_dict(cls, d: dict, n_platforms: int = 2,
                       source: str | None = None) -> ErrorParameters:
        """From ``{name: value}`` in file units (mm, deg); every name must be present once."""
        names = parameter_names(n_platforms)
        if not isinstance(d, dict):
            raise InputError('"errors" must be an object of name: value', file=source)
        unknown = sorted(set(d) - set(names))
        if unknown:
            hint = (" (platform-2 names on a one-platform machine?)"
                    if n_platforms == 1 and set(unknown) <= ALL_NAMES else "")
            raise InputError(f"unknown parameter name(s) {', '.join(unknown[:5])}"
                             f"{' ...' if len(unknown) > 5 else ''}{hint}", file=source)
        missing = [n for n in names if n not in d]
        if missing:
            raise InputError(f"missing parameter(s) {', '.join(missing[:5])}"
                             f"{' ...' if len(missing) > 5 else ''} ({len(missing)} of "
                             f"{len(names)}); every parameter must be given", file=source)
        vals = np.empty(len(names))
        for k, n in enumerate(names):
            v = d[n]
            try:
                x = float(v) if isinstance(v, int | float) and not isinstance(v, bool) \
                    else math.nan
            except OverflowError:
                x = math.inf
            if not math.isfinite(x):
                shown = repr(v) if len(repr(v)) <= 40 else repr(v)[:37] + "..."
                raise InputError(f"expected a finite number, got {shown}", file=source,
                                 column=n)
            vals[k] = math.radians(x) if is_angle_name(n) else x
        return cls(names, vals)

    @property
    def n_platforms(self) -> int:
        return 2 if len(self.names) == 123 else 1

    @property
    def is_angle(self) -> np.ndarray:
        return np.array([is_angle_name(n) for n in self.names])

    def to_file_dict(self) -> dict[str, float]:
        """``{name: value}`` in file units (mm, deg), SPEC order."""
        return {n: (math.degrees(v) if is_angle_name(n) else float(v))
                for n, v in zip(self.names, self.values, strict=True)}

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no parameter named {name!r}") from None

    def __getitem__(self, name: str) -> float:
        return float(self.values[self.index(name)])

    def with_values(self, values: np.ndarray) -> ErrorParameters:
        return ErrorParameters(self.names, values)

    def replace(self, **named: float) -> ErrorParameters:
        """A copy with some named values changed (mm, rad)."""
        v = self.values.copy()
        for n, x in named.items():
            v[self.index(n)] = x
        return ErrorParameters(self.names, v)

    def leg(self, platform: int, module: int) -> dict[str, float]:
        """The 19 values of leg (platform, module), 1-based, by base name (mm, rad)."""
        return {p: self[f"{p}_{platform}{module}"] for p in LEG_PARAMETERS}

    def leg_blocks(self) -> np.ndarray:
        """Leg blocks as an array, shape (n_platforms, 3, 19), mm and rad."""
        n = self.n_platforms
        return self.values[: 57 * n].reshape(n, 3, 19)

    def platform_offsets(self) -> np.ndarray:
        """Platform centre errors (dX_oj, dY_oj, dZ_oj), shape (n_platforms, 3), mm."""
        n = self.n_platforms
        return self.values[57 * n: 57 * n + 3 * n].reshape(n, 3)

    def module_angles(self) -> np.ndarray:
        """Module azimuth errors dd_1..dd_3, shape (3,), rad."""
        return self.values[-3:]
