"""The 123 named geometric error parameters and the model file (SPEC §4, §10.3).

Values are held in mm and rad; files use mm and deg. The order is the SPEC
order: six leg blocks of 19 in the order (1,1), (1,2), (1,3), (2,1), (2,2),
(2,3), then the platform centre errors and the module azimuth errors.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hipcal.csvio import atomic_write_text, read_text_file
from hipcal.errors import InputError
from hipcal.machine import Machine, default_machine, machine_from_dict

__all__ = ["LEG_PARAMETERS", "ALL_NAMES", "parameter_names", "is_angle_name", "ErrorParameters",
           "Model", "read_model", "write_model", "prior_std", "model_from_dict", "model_json",
           "sha256_file"]

#: Per-leg block of 19 (SPEC §4), in order.
LEG_PARAMETERS: tuple[str, ...] = (
    "dL", "dl", "dra_x", "dra_y", "dra_z", "drb_x", "drb_y", "drb_z", "db",
    "da1", "da2", "da3", "da4", "da5", "dal1", "dal2", "dal3", "dal4", "dal5",
)
_ANGLE_BASES = {"db", "dal1", "dal2", "dal3", "dal4", "dal5", "dd"}


def parameter_names(n_platforms: int = 2) -> tuple[str, ...]:
    """All parameter names of a machine with ``n_platforms`` platforms (123 or 63)."""
    names = [f"{p}_{j}{i}" for j in range(1, n_platforms + 1) for i in (1, 2, 3)
             for p in LEG_PARAMETERS]
    for j in range(1, n_platforms + 1):
        names += [f"dX_o{j}", f"dY_o{j}", f"dZ_o{j}"]
    names += ["dd_1", "dd_2", "dd_3"]
    return tuple(names)


ALL_NAMES: frozenset[str] = frozenset(parameter_names(2))


def is_angle_name(name: str) -> bool:
    """True for parameters held in rad (deg in files)."""
    return name.rsplit("_", 1)[0] in _ANGLE_BASES


def prior_std(machine: Machine, names: tuple[str, ...] | None = None) -> np.ndarray:
    """Prior standard deviation of each parameter (mm or rad), SPEC §7.4."""
    names = names or parameter_names(machine.n_platforms)
    return np.array([machine.prior_overrides.get(
        n, machine.prior_angle if is_angle_name(n) else machine.prior_length) for n in names])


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
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise InputError(f"expected a finite number, got {v!r}", file=source, column=n)
            vals[k] = math.radians(v) if is_angle_name(n) else float(v)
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


@dataclass(frozen=True)
class Model:
    """A machine with its error vector: what ``--model model.json`` selects (SPEC §10.3).

    Attributes
    ----------
    machine : Machine
    errors : ErrorParameters
    calibration : dict or None
        Provenance of a calibrated model (method, dataset sha256, rank, metrics).
    simulation : dict or None
        For a truth model written by ``hipcal simulate``: how the data were made.
    """

    machine: Machine
    errors: ErrorParameters
    calibration: dict | None = None
    simulation: dict | None = None

    @classmethod
    def nominal(cls, machine: Machine | None = None) -> Model:
        machine = machine or default_machine()
        return cls(machine, ErrorParameters.zeros(machine.n_platforms))

    def to_dict(self) -> dict:
        d = {"format": "hipcal-model", "version": 1, "machine": self.machine.to_dict(),
             "errors": self.errors.to_file_dict(), "units": {"length": "mm", "angle": "deg"}}
        if self.calibration is not None:
            d["calibration"] = self.calibration
        if self.simulation is not None:
            d["simulation"] = self.simulation
        return d


def model_from_dict(d: object, source: str | None = None) -> Model:
    """Build a :class:`Model` from the SPEC §10.3 structure, with clear errors."""
    if not isinstance(d, dict):
        raise InputError("expected a JSON object", file=source)
    if d.get("format") != "hipcal-model":
        raise InputError(f'"format" must be "hipcal-model", got {d.get("format")!r}', file=source)
    if d.get("version") != 1:
        raise InputError(f'unsupported "version" {d.get("version")!r}; this hipcal reads 1',
                         file=source)
    units = d.get("units", {"length": "mm", "angle": "deg"})
    if units != {"length": "mm", "angle": "deg"}:
        raise InputError(f'"units" must be {{"length": "mm", "angle": "deg"}}, got {units!r}',
                         file=source)
    unknown = sorted(set(d) - {"format", "version", "machine", "errors", "units", "calibration",
                               "simulation"})
    if unknown:
        raise InputError(f"unknown field(s) {', '.join(unknown)}", file=source)
    machine = machine_from_dict(d["machine"], source) if "machine" in d else default_machine()
    if "errors" not in d:
        raise InputError('missing "errors"', file=source)
    errors = ErrorParameters.from_file_dict(d["errors"], machine.n_platforms, source)
    for key in ("calibration", "simulation"):
        if d.get(key) is not None and not isinstance(d[key], dict):
            raise InputError(f'"{key}" must be an object', file=source)
    return Model(machine, errors, d.get("calibration"), d.get("simulation"))


def read_model(path: str | Path) -> Model:
    """Read a model JSON file (SPEC §10.3)."""
    text = read_text_file(path)
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"not valid JSON: {exc.msg} at line {exc.lineno}, column {exc.colno}",
                         file=str(path)) from None
    return model_from_dict(d, str(path))


def model_json(model: Model) -> str:
    return json.dumps(model.to_dict(), indent=2) + "\n"


def write_model(path: str | Path, model: Model) -> None:
    """Write a model JSON file (atomic)."""
    atomic_write_text(path, model_json(model))


def sha256_file(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
