"""The calibration pipeline: identifiability -> estimation -> validation (SPEC §7, §11).

:func:`calibrate` is what ``hipcal calibrate`` runs, as one library call that a
notebook user can make directly. It returns a :class:`Calibration` holding every
number the report shows; writing files is :mod:`hipcal.report`'s job.
"""

from __future__ import annotations

import datetime as _dt
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from hipcal import __version__
from hipcal.data import Dataset
from hipcal.errors import InputError, SolveError
from hipcal.estimators import ESTIMATORS, Estimate, estimate, estimator, frame_uncertainty
from hipcal.identify import DEFAULT_NOISE_DEG, Identifiability, identifiability
from hipcal.machine import Machine
from hipcal.model import Model
from hipcal.sensor import SensorModel, default_sensor, sensor_model
from hipcal.validate import Validation, validate

log = logging.getLogger(__name__)

__all__ = ["Calibration", "calibrate", "fit_ratio", "POOR_FIT_FACTOR", "UNUSABLE_FIT_FACTOR"]


@dataclass(frozen=True, eq=False)
class Calibration:
    """Everything one calibration run determined.

    Attributes
    ----------
    machine : Machine
        Nominal machine (geometry and priors).
    dataset : Dataset
        Calibration data.
    identifiability : Identifiability
        At the nominal machine on the calibration data.
    estimate : Estimate
        Result of the chosen method.
    validation : Validation
        Before/after metrics, in-sample and held-out.
    model : Model
        The calibrated model, with provenance in ``model.calibration``.
    comparison : dict
        Other methods run for comparison: method -> (Estimate, Validation).
    validation_dataset : Dataset or None
    timings : dict
        Wall time of each stage, s.
    notes : tuple of str
        Plain statements the report must carry (warnings, data limits).
    frame_uncertainty_deg : ndarray, shape (P, 3) or None
        Posterior std of each platform's absolute attitude at home (alpha, beta,
        gamma), deg (SPEC §7.7); None when not computed (paper/base methods).
    severe : tuple of str
        The notes that put the result itself in doubt (shown as warnings).
    prediction : hipcal.plan.Prediction or None
        Accuracy predicted for this dataset from the linearised posterior, before
        looking at the measured attitudes (issue 4): set beside the achieved one.
    """

    machine: Machine
    dataset: Dataset
    identifiability: Identifiability
    estimate: Estimate
    validation: Validation
    model: Model
    comparison: dict[str, tuple[Estimate, Validation]] = field(default_factory=dict)
    validation_dataset: Dataset | None = None
    timings: dict[str, float] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    frame_uncertainty_deg: np.ndarray | None = None
    severe: tuple[str, ...] = ()
    prediction: object | None = None

    @property
    def sensor(self) -> str:
        return self.estimate.sensor_kind

    @property
    def usable(self) -> bool:
        """False when the model misses the data by far more than the noise
        (:data:`UNUSABLE_FIT_FACTOR`): it must not drive a machine."""
        return fit_ratio(self.estimate) <= UNUSABLE_FIT_FACTOR

    @property
    def method(self) -> str:
        return self.estimate.method

    def summary_lines(self) -> list[str]:
        """A short plain-text summary (what ``hipcal calibrate`` prints)."""
        idn, v = self.identifiability, self.validation
        lines = [
            f"data: {self.dataset.source}: {self.dataset.n_groups} groups, "
            f"{idn.n_residuals} scalar attitude measurements",
            f"identifiability: rank {idn.rank} of {len(idn.names)} parameters, condition "
            f"number {idn.condition:.3g}",
            f"method: {self.method} ({self.estimate.message}; {self.estimate.iterations} "
            f"Jacobian evaluations); attitude sensors: {self.sensor}",
        ]
        def fmt(m, j):
            return " / ".join(f"{x:.4f}" for x in m.rms[j])

        for j in range(self.dataset.n_platforms):
            lines.append(f"platform {j + 1} RMS error alpha/beta/gamma (deg): in-sample "
                         f"{fmt(v.in_before, j)} -> {fmt(v.in_after, j)}; held-out at the "
                         f"measured poses ({v.heldout}) "
                         f"{fmt(v.out_before, j)} -> {fmt(v.out_after, j)}")
        if self.prediction is not None and self.prediction.heldout is not None:
            for j in range(self.dataset.n_platforms):
                pr = " / ".join(f"{x:.4f}" for x in self.prediction.heldout.rms_deg[j])
                lines.append(f"platform {j + 1} predicted held-out RMS at the measured poses "
                             f"(deg, from the design alone): {pr}; achieved {fmt(v.out_after, j)}")
            ws = self.prediction.evaluations[0]
            lines.append(f"predicted compensated RMS away from the measured poses, over the "
                         f"{ws.name} (deg): "
                         + " / ".join(f"{x:.4f}" for x in ws.compensated_rms_deg)
                         + " (what to expect for other commands; hipcal plan designs better "
                         "pose sets)")
        for name, (_, val) in self.comparison.items():
            rms = "; ".join(f"p{j + 1} " + " / ".join(f"{x:.4f}" for x in val.out_after.rms[j])
                            for j in range(self.dataset.n_platforms))
            lines.append(f"for comparison, method {name}: held-out RMS (deg) {rms}")
        if self.frame_uncertainty_deg is not None:
            qualifier = "" if self.estimate.sensor_model.has_parameters else \
                " if the sensors are ideal"
            for j, u in enumerate(self.frame_uncertainty_deg):
                lines.append(f"platform {j + 1} absolute frame uncertainty alpha/beta/gamma "
                             f"(deg, 1 sigma{qualifier}): " + " / ".join(f"{x:.4f}" for x in u))
        lines += [f"note: {n}" for n in self.notes]
        return lines


def _provenance(dataset: Dataset, idn: Identifiability, est: Estimate,
                val: Validation, frame: np.ndarray | None) -> dict:
    sensor = {"model": est.sensor_kind}
    if est.sensor is not None and est.sensor.size:
        sensor["parameters_deg"] = dict(zip(est.sensor.names, map(
            float, est.sensor.in_file_units(est.sensor_values)), strict=True))
        sensor["std_deg"] = dict(zip(est.sensor.names, map(
            float, est.sensor.in_file_units(est.sensor_std)), strict=True))
    if frame is not None:
        sensor["frame_uncertainty_deg"] = {f"platform{j + 1}": [float(x) for x in u]
                                           for j, u in enumerate(frame)}
    return {
        "fit_ratio": fit_ratio(est),
        "usable": fit_ratio(est) <= UNUSABLE_FIT_FACTOR,
        "sensor": sensor,
        "method": est.method,
        "hipcal_version": __version__,
        "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "dataset": dataset.source,
        "dataset_sha256": dataset.sha256,
        "groups": dataset.n_groups,
        "scalar_measurements": idn.n_residuals,
        "rank": idn.rank,
        "condition_number": idn.condition,
        "base_parameters": list(idn.base),
        "noise_deg": float(np.rad2deg(est.noise)),
        "iterations": est.iterations,
        "cost": est.cost,
        "status": est.message,
        "std": dict(zip(est.names, [float(np.rad2deg(s)) if n.startswith(("db", "dal", "dd"))
                                    else float(s) for n, s in zip(est.names, est.std,
                                                                  strict=True)], strict=True)),
        "metrics": val.as_dict(),
    }


def calibrate(machine: Machine, dataset: Dataset, *, method: str = "map",
              validation: Dataset | None = None, noise_deg: float = DEFAULT_NOISE_DEG,
              compare: tuple[str, ...] = ("paper",), sensor: str | SensorModel | None = None,
              progress: Callable[[str, int, int], None] | None = None,
              **options: object) -> Calibration:
    """Calibrate ``machine`` on ``dataset`` (SPEC §7).

    Parameters
    ----------
    machine : Machine
    dataset : Dataset
        Calibration groups.
    method : str
        A method of :data:`hipcal.estimators.ESTIMATORS` (``map``, ``base``, ``paper``).
    validation : Dataset, optional
        Held-out groups; without it, leave-one-group-out cross-validation.
    noise_deg : float
        Attitude std of one measurement row, deg (where the data give none).
    compare : tuple of str
        Further methods to run and validate for comparison (e.g. the paper's); with a
        sensor model only those that estimate its parameters.
    sensor : str or SensorModel, optional
        Attitude sensor model of :data:`hipcal.sensor.SENSOR_MODELS` (SPEC §7.7).
        Default: ``imu`` when the dataset has a run column or reference rows, else
        ``ideal``.
    progress : callable(stage, done, total), optional
        Called during cross-validation.
    options :
        Passed to :func:`hipcal.estimators.estimate` (``max_nfev``, ``paper_iterations``,
        ``paper_lambda``).

    Returns
    -------
    Calibration
        An estimate that did not converge is a result too: ``estimate.success`` is
        False and the first (severe) note says so.
    """
    chosen = estimator(method)
    if validation is not None and validation.n_platforms != dataset.n_platforms:
        raise InputError("the validation set has a different number of platforms",
                         file=validation.source)
    if validation is None and dataset.n_groups < 2:
        raise InputError("leave-one-group-out validation needs at least 2 groups "
                         "(or give --validate)", file=dataset.source)
    sensor = sensor_model(sensor or default_sensor(dataset))
    timings = {}
    t0 = time.perf_counter()
    idn = identifiability(machine, dataset, noise=np.deg2rad(noise_deg), sensor=sensor)
    timings["identifiability"] = time.perf_counter() - t0

    def fit(m: str) -> Estimate:
        t = time.perf_counter()
        est = estimate(machine, dataset, m, noise_deg=noise_deg, ident=idn, sensor=sensor,
                       **options)
        timings[f"estimate_{m}"] = time.perf_counter() - t
        return est

    def check(m: str, est: Estimate) -> Validation:
        t = time.perf_counter()
        cb = None if progress is None else (lambda k, n: progress(f"cross-validation ({m})",
                                                                   k, n))
        val = validate(machine, dataset, est, validation=validation, noise_deg=noise_deg,
                       progress=cb, **options)
        timings[f"validate_{m}"] = time.perf_counter() - t
        return val

    est = fit(chosen.name)
    val = check(chosen.name, est)
    # With sensor parameters only the methods that estimate them can be compared.
    others = [m for m in compare if m != chosen.name]
    skipped = [m for m in others if sensor.has_parameters and m in ESTIMATORS
               and not ESTIMATORS[m].sensor_parameters]
    comparison = {}
    failed = []
    for m in others:
        if m in skipped:
            continue
        try:
            other = fit(m)
            if other.success:
                comparison[m] = (other, check(m, other))
            else:
                failed.append(f"comparison method {m} failed on this data: {other.message}")
        except InputError as exc:   # a comparison must not sink the calibration itself
            failed.append(f"comparison method {m} failed on this data: {exc.reason}")
    frame = (np.rad2deg(frame_uncertainty(machine, est)) if est.covariance is not None
             else None)
    sensor_notes, sensor_severe = sensor.calibration_notes(dataset, idn, frame)
    notes = list(est.warnings) + sensor_notes + failed
    severe = list(est.warnings) + sensor_severe
    fit_note = _fit_warning(est)
    if fit_note:
        notes.insert(0, fit_note)
        severe.append(fit_note)
    if not est.success:
        notes.insert(0, f"{est.message}: the model is where the solver stopped, not a "
                        "calibration; do not use it")
        severe.append(notes[0])
    missed = int((dataset.measured & ~np.isfinite(val.predicted_in).all(axis=2)).sum())
    if missed:
        notes.append(f"the calibrated model cannot reach {missed} of the measured "
                     "(group, platform) configurations at their measured module displacements; "
                     "the in-sample metrics leave them out")
        severe.append(notes[-1])
    held_measured = np.isfinite(val.heldout_measured).all(axis=2)
    if validation is None:      # leave-one-group-out never holds out reference rows
        held_measured &= ~dataset.reference[:, None]
    unpredicted = int((held_measured & ~np.isfinite(val.predicted_out).all(axis=2)).sum())
    if unpredicted:
        notes.append(f"{unpredicted} held-out (group, platform) predictions failed: the refit "
                     "without that group did not converge or cannot reach it; the held-out "
                     "metrics leave them out, which flatters them")
        severe.append(notes[-1])
    if skipped:
        notes.append(f"comparison method(s) {', '.join(skipped)} not run: they have no sensor "
                     "model")
    n_det = idn.rank
    notes.append(
        f"the data determine {n_det} independent combinations of the {len(idn.names)} error "
        f"parameters; the other {len(idn.names) - n_det} directions have no effect on the "
        "measured attitudes and are not identified"
        + (f" (the {chosen.name} estimate keeps them at their prior mean 0)" if chosen.prior
           else ""))
    if idn.n_residuals < len(idn.names):
        notes.append(f"only {idn.n_residuals} scalar measurements exist for "
                     f"{len(idn.names)} parameters")
    prediction = None
    if chosen.prior:        # the prediction is that of the linearised posterior with priors
        from hipcal.plan import predicted_for_dataset

        t = time.perf_counter()
        try:
            prediction = predicted_for_dataset(machine, dataset, noise_deg=noise_deg,
                                               sensor=sensor.name)
        except (InputError, SolveError) as exc:
            notes.append(f"the accuracy of this design could not be predicted: {exc.reason}")
        timings["prediction"] = time.perf_counter() - t
    model = Model(machine, est.errors, _provenance(dataset, idn, est, val, frame))
    return Calibration(machine, dataset, idn, est, val, model, comparison, validation, timings,
                       tuple(notes), frame, tuple(severe), prediction)


#: In-sample residual RMS (in units of the attitude noise) above which the model does not
#: explain the data (a severe note) ...
POOR_FIT_FACTOR = 10.0
#: ... and above which the model must not be used at all (the CLI withholds model.json).
UNUSABLE_FIT_FACTOR = 100.0


def fit_ratio(est: Estimate) -> float:
    """In-sample whitened residual RMS: 1 when the model explains the data to the noise."""
    return float(np.sqrt(2.0 * est.cost / max(est.n_residuals, 1)))


def _fit_warning(est: Estimate) -> str | None:
    rms = fit_ratio(est)
    if rms <= POOR_FIT_FACTOR:
        return None
    return (f"the calibrated model does not fit the data: the in-sample attitude residual RMS "
            f"is {rms * np.rad2deg(est.noise):.3g} deg, {rms:.0f} times the assumed noise of "
            f"{np.rad2deg(est.noise):.3g} deg. The data are inconsistent with this machine and "
            "sensor model (wrong units or columns, a wrong machine file, IMU headings or mounts "
            "with --sensor ideal, or a larger noise than assumed); do not use this model")
