"""A machine with its error vector, and the model JSON file (SPEC §10.3).

Values are held in mm and rad; the file uses mm and deg.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

from hipcal.csvio import atomic_write_text, read_text_file
from hipcal.errors import InputError
from hipcal.machine import Machine, default_machine, machine_from_dict
from hipcal.params import ErrorParameters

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
