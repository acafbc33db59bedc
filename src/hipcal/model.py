"""A machine with its error vector, and the model JSON file (SPEC §10.3).

Values are held in mm and rad; the file uses mm and deg.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hipcal.csvio import atomic_write_text, read_text_file
from hipcal.errors import InputError
from hipcal.jsonio import NonFinite, dumps_strict, loads_checked
from hipcal.machine import Machine, default_machine, machine_from_dict
from hipcal.params import ErrorParameters, check_error_sizes

__all__ = ["Model", "read_model", "write_model", "model_from_dict", "model_json", "sha256_file"]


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
    sensor : dict or None
        Estimated sensor properties a calibration keeps (SPEC §12): ``{"latency_ms":
        {"1": tau_1, "2": tau_2}, "latency_std_ms": {...}}``; never used for compensation.
    """

    machine: Machine
    errors: ErrorParameters
    calibration: dict | None = None
    simulation: dict | None = None
    sensor: dict | None = None

    @classmethod
    def nominal(cls, machine: Machine | None = None) -> Model:
        machine = machine or default_machine()
        return cls(machine, ErrorParameters.zeros(machine.n_platforms))

    def to_dict(self) -> dict:
        d = {"format": "hipcal-model", "version": 1, "machine": self.machine.to_dict(),
             "errors": self.errors.to_file_dict(), "units": {"length": "mm", "angle": "deg"}}
        d.update({k: getattr(self, k) for k in ("calibration", "simulation", "sensor")
                  if getattr(self, k) is not None})        # provenance: only what exists
        return d


def model_from_dict(d: object, source: str | None = None) -> Model:
    """Build a :class:`Model` from the SPEC §10.3 structure, with clear errors.

    Beyond the structure, every error value must be a finite number small against
    the machine's geometry (:func:`hipcal.params.check_error_sizes`).
    """
    if not isinstance(d, dict):
        raise InputError(f"expected a JSON object, got {_json_kind(d)}", file=source)
    if d.get("format") != "hipcal-model":
        raise InputError(f'"format" must be "hipcal-model", got {d.get("format")!r}', file=source)
    version = d.get("version")
    if type(version) is not int or version != 1:      # true == 1 in Python: not a version
        raise InputError(f'unsupported "version" {_show(version)}; this hipcal reads 1',
                         file=source)
    units = d.get("units", {"length": "mm", "angle": "deg"})
    if units != {"length": "mm", "angle": "deg"}:
        raise InputError(f'"units" must be {{"length": "mm", "angle": "deg"}}, got {units!r}',
                         file=source)
    unknown = sorted(set(d) - {"format", "version", "machine", "errors", "units", "calibration",
                               "simulation", "sensor"})
    if unknown:
        raise InputError(f"unknown field(s) {', '.join(unknown)}", file=source)
    if "machine" in d and not isinstance(d["machine"], dict):
        raise InputError(f'"machine" must be an object (the tables of a machine file) or left '
                         f"out, got {_json_kind(d['machine'])}", file=source)
    machine = machine_from_dict(d["machine"], source) if "machine" in d else default_machine()
    if "errors" not in d:
        raise InputError('missing "errors"', file=source)
    errors = ErrorParameters.from_file_dict(d["errors"], machine.n_platforms, source)
    check_error_sizes(machine, errors, source)
    for key in ("calibration", "simulation", "sensor"):
        if d.get(key) is not None and not isinstance(d[key], dict):
            raise InputError(f'"{key}" must be an object', file=source)
    return Model(machine, errors, _absent_as_none(d.get("calibration")),
                 _absent_as_none(d.get("simulation")), _absent_as_none(d.get("sensor")))


def _json_kind(v: object) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, list):
        return "a list"
    if isinstance(v, str):
        return "a string"
    if isinstance(v, int | float):
        return "a number"
    return type(v).__name__


def _show(v: object) -> str:
    text = repr(v)
    return text if len(text) <= 40 else text[:37] + "..."


def _absent_as_none(v: Any) -> Any:
    """Provenance with the NaN/Infinity tokens of older files read as absent (None)."""
    if isinstance(v, NonFinite):
        return None
    if isinstance(v, dict):
        return {k: _absent_as_none(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_absent_as_none(x) for x in v]
    return v


def read_model(path: str | Path) -> Model:
    """Read a model JSON file (SPEC §10.3); every problem is an :class:`InputError`."""
    d = loads_checked(read_text_file(path), str(path))
    return model_from_dict(d, str(path))


def model_json(model: Model) -> str:
    """The model file's text: strict JSON (absent values as null, never NaN)."""
    return dumps_strict(model.to_dict(), indent=2) + "\n"


def write_model(path: str | Path, model: Model) -> None:
    """Write a model JSON file (atomic)."""
    atomic_write_text(path, model_json(model))


def sha256_file(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
