"""The calibration pipeline: identifiability -> estimation -> validation (SPEC §7, §11).

:func:`calibrate` is what ``hipcal calibrate`` runs, as one library call that a
notebook user can make directly. It returns a :class:`Calibration` holding every
number the report shows; writing files is :mod:`hipcal.report`'s job.
"""

from __future__ import annotations

import datetime as _dt
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from hipcal import __version__
from hipcal.assess import GAIT_LAW, GaitCheck, gait_check
from hipcal.data import Dataset
from hipcal.errors import InputError, SolveError
from hipcal.estimators import ESTIMATORS, Estimate, estimate, estimator, frame_uncertainty
from hipcal.identify import (
    DEFAULT_NOISE_DEG,
    Identifiability,
    attitude_residuals,
    check_memory,
    identifiability,
)
from hipcal.kinematics import many_small_calls
from hipcal.machine import Machine
from hipcal.model import Model
from hipcal.names import parameter_names
from hipcal.params import ErrorParameters
from hipcal.sensor import SensorModel, default_sensor, sensor_layout, sensor_model
from hipcal.validate import Validation, validate
from hipcal.verdict import DEFAULT_TARGET_DEG, Reason, Verdict

if TYPE_CHECKING:
    from hipcal.assess import ShimAdvice, TwoStation
    from hipcal.priors import PriorFit

log = logging.getLogger(__name__)

__all__ = ["Calibration", "FigureData", "calibrate", "fit_ratio", "POOR_FIT_FACTOR",
           "UNUSABLE_FIT_FACTOR", "GaitCheck", "gait_check", "AttitudeErrors", "GAIT_LAW",
           "PaperComparison", "paper_comparison"]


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
    prediction : hipcal.predict.Prediction or None
        Accuracy predicted for this dataset from the linearised posterior, before
        looking at the measured attitudes (issue 4): set beside the achieved one.
    gait : GaitCheck or None
        The identified model along one cycle of :data:`GAIT_LAW`: nominal and
        compensated commands and their limit check, or why they could not be
        computed (the report's Fig. 4 and joint usage). None: not computed.
    attitude_errors : AttitudeErrors or None
        Model − measurement attitude errors per group before and after (Fig. 7).
    prior_fit : hipcal.priors.PriorFit or None
        With ``priors="fit"``: the prior scales fitted to the data (then
        :attr:`machine` carries the fitted priors); None with the machine's priors.
    paper : PaperComparison or None
        The paper's Tables III and V when the dataset is the paper's Table IV
        (:func:`hipcal.bundled.matches_paper`); None otherwise.
    verdict : hipcal.verdict.Verdict or None
        Whether to use the result, with its ranked reasons (issue 11); None only for a
        Calibration built by hand.
    target_deg : float
        The accuracy asked for (RMS per axis, deg), against which the verdict judges.
    two_station : hipcal.assess.TwoStation or None
        Both platforms along the gait under ``--platform 1 | 2 | both`` commands of
        the identified model (two-platform machines).
    shim_advice : hipcal.assess.ShimAdvice or None
        The ``hipcal adjust`` recommendation and its predicted gain.
    prior_mean : ErrorParameters or None
        The prior mean the estimate started from (``--prior-model``); None = 0.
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
    gait: GaitCheck | None = None
    attitude_errors: AttitudeErrors | None = None
    prior_fit: PriorFit | None = None
    paper: PaperComparison | None = None
    verdict: Verdict | None = None
    target_deg: float = DEFAULT_TARGET_DEG
    two_station: TwoStation | None = None
    shim_advice: ShimAdvice | None = None
    prior_mean: ErrorParameters | None = None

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
            *self.verdict_lines(),
            f"identifiability: rank {idn.rank} of {len(idn.names)} parameters, condition "
            f"number {idn.condition:.3g}",
            f"method: {self.method} ({solver_words(self.estimate.message)}; "
            f"{self.estimate.iterations} Jacobian evaluations); attitude sensors: {self.sensor}",
        ]
        # A platform without measurements has no statistics: say so once, no nan lines.
        measured = [j for j in range(self.dataset.n_platforms)
                    if self.dataset.measured[:, j].any()]
        lines += [f"platform {j + 1}: not measured in this dataset (no accuracy to report)"
                  for j in range(self.dataset.n_platforms) if j not in measured]
        if self.prior_fit is not None:
            lines.append(self.prior_fit.summary_line())
        def fmt(m, j):
            return " / ".join(f"{x:.4f}" for x in m.rms[j])

        for j in measured:
            lines.append(f"platform {j + 1} RMS error alpha/beta/gamma (deg): in-sample "
                         f"{fmt(v.in_before, j)} -> {fmt(v.in_after, j)}; held-out at the "
                         f"measured poses ({v.heldout}) "
                         f"{fmt(v.out_before, j)} -> {fmt(v.out_after, j)}")
        if self.prediction is not None and self.prediction.heldout is not None:
            for j in measured:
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
                            for j in measured)
            lines.append(f"for comparison, method {name}: held-out RMS (deg) {rms}")
        if self.frame_uncertainty_deg is not None:
            qualifier = "" if self.estimate.sensor_model.has_parameters else \
                " if the sensors are ideal"
            for j, u in enumerate(self.frame_uncertainty_deg):
                lines.append(f"platform {j + 1} absolute frame uncertainty alpha/beta/gamma "
                             f"(deg, 1 sigma{qualifier}): " + " / ".join(f"{x:.4f}" for x in u))
        if self.estimate.sensor is not None:         # e.g. the latencies (SPEC §12)
            lines += self.estimate.sensor_model.summary_lines(
                self.estimate.sensor, self.estimate.sensor_values, self.estimate.sensor_std)
        lines += self.two_station_lines()
        lines += [f"note: {n}" for n in self.notes]
        return lines

    def verdict_lines(self) -> list[str]:
        """The verdict headline, then one line per reason that is not ``info``."""
        if self.verdict is None:
            return []
        out = [self.verdict.headline()]
        out += [f"  {r.level}: {r.line()}" for r in self.verdict.reasons if r.level != "info"]
        return out

    def two_station_lines(self) -> list[str]:
        """The two-station trade-off and the shim advice, one line each."""
        ts, out = self.two_station, []
        if ts is None:
            return out
        for case in ("nominal", "1", "2", "both"):
            if case not in ts.max_deg:
                continue
            what = "nominal commands" if case == "nominal" else f"--platform {case}"
            m = ts.max_deg[case]
            out.append(f"two stations along the {ts.law} gait, {what}: max error (deg) "
                       + "; ".join(f"p{j + 1} " + " / ".join(f"{x:.3f}" for x in m[j])
                                   for j in range(m.shape[0])))
        adv = self.shim_advice
        if adv is not None and adv.recommended and adv.shim_mm is not None:
            out.append("slider shims (platform 2, mm): "
                       + " / ".join(f"{x:+.3f}" for x in adv.shim_mm)
                       + f" would bring --platform both from {np.nanmax(adv.before_max_deg):.3f}"
                       f" to {np.nanmax(adv.after_max_deg):.3f} deg max; {adv.action}")
        elif adv is not None and adv.recommended:
            out.append(f"slider shims: {adv.message}")
        return out

    def with_gait_law(self, law: str) -> Calibration:
        """This calibration with :attr:`gait`, :attr:`two_station` and :attr:`shim_advice`
        along another gait law.

        Raises
        ------
        InputError
            Unknown law.
        """
        from hipcal.assess import shim_advice, two_station

        gait = gait_check(self.machine, self.estimate.errors, law)
        trade = two_station(self.machine, self.estimate.errors, law=law)
        return replace(self, gait=gait, two_station=trade,
                       shim_advice=shim_advice(self.machine, self.estimate.errors, trade,
                                               self.target_deg))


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


@many_small_calls
def calibrate(machine: Machine, dataset: Dataset, *, method: str = "map",
              validation: Dataset | None = None, noise_deg: float = DEFAULT_NOISE_DEG,
              compare: tuple[str, ...] = ("paper",), sensor: str | SensorModel | None = None,
              progress: Callable[[str, int, int], None] | None = None,
              priors: str = "machine", target_deg: float = DEFAULT_TARGET_DEG,
              prior_model: ErrorParameters | Model | None = None, loo: str = "auto",
              on_figures: Callable[[FigureData], None] | None = None,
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
    priors : str
        ``machine``: the machine's prior std; ``fit``: scales fitted to the data first
        (:func:`hipcal.priors.fit_priors`), then everything runs with the fitted priors.
    target_deg : float
        The accuracy asked for (RMS per axis, deg): the verdict judges the design's
        predicted accuracy and the shim advice the two-station compromise against it.
    prior_model : ErrorParameters or Model, optional
        A previous model (e.g. ``hipcal adjust``'s): its errors become the prior mean
        and the start, so a short verification run refines it.
    loo : str
        Leave-one-group-out mode (:data:`hipcal.validate.LOO_MODES`): ``auto`` (linearised
        folds for map, with any sensor model, and for paper with ideal sensors; else exact
        refits) or ``exact``.
    on_figures : callable(FigureData), optional
        Called once, as soon as everything the report's figures show is known (after
        the chosen method's estimate and validation, before the comparison methods,
        the prediction and the verdict): ``hipcal calibrate`` hands the figures to
        its rendering workers there, so that they draw while the rest is computed
        (issue 13). The data are those the returned :class:`Calibration` holds.
    options :
        Passed to :func:`hipcal.estimators.estimate` (``max_nfev``, ``paper_iterations``,
        ``paper_lambda``).

    Returns
    -------
    Calibration
        An estimate that did not converge is a result too: ``estimate.success`` is
        False and the first (severe) note says so.

    Raises
    ------
    InputError
        Bad requests or data; a dataset whose Jacobians would exceed
        :data:`hipcal.identify.MEMORY_LIMIT_BYTES` is refused before any work
        (:func:`hipcal.identify.check_memory`).
    """
    chosen = estimator(method)
    if validation is not None and validation.n_platforms != dataset.n_platforms:
        raise InputError("the validation set has a different number of platforms",
                         file=validation.source)
    if validation is None and dataset.n_groups < 2:
        raise InputError("leave-one-group-out validation needs at least 2 groups "
                         "(or give --validate)", file=dataset.source)
    sensor = sensor_model(sensor or default_sensor(dataset))
    if not (math.isfinite(target_deg) and target_deg > 0):
        raise InputError(f"must be > 0, got {target_deg}", option="target_deg")
    # Refused before any work when the Jacobians would not fit in memory (issue 10); a
    # sensor model the data cannot carry is reported where it always was, below.
    try:
        n_sensor = sensor_layout(sensor, dataset).size
    except InputError:
        n_sensor = 0
    check_memory(dataset, len(parameter_names(machine.n_platforms)) + n_sensor)
    prior_mean = prior_model.errors if isinstance(prior_model, Model) else prior_model
    if prior_mean is not None:
        options = {**options, "prior_mean": prior_mean}
    flagged: list[Reason] = []
    timings = {}
    prior_fit = _fit_priors(machine, dataset, priors, sensor, noise_deg, options, timings)
    if prior_fit is not None:
        machine = prior_fit.machine
    t0 = time.perf_counter()
    # The nominal Jacobian once: identifiability and each fit's first evaluation share it.
    nominal = None if sensor.has_parameters else attitude_residuals(
        machine, ErrorParameters.zeros(machine.n_platforms), dataset,
        noise=math.radians(noise_deg))
    idn = identifiability(machine, dataset, noise=np.deg2rad(noise_deg), sensor=sensor,
                          residuals=nominal)
    timings["identifiability"] = time.perf_counter() - t0

    def fit(m: str) -> Estimate:
        t = time.perf_counter()
        est = estimate(machine, dataset, m, noise_deg=noise_deg, ident=idn, sensor=sensor,
                       nominal=nominal, **options)
        timings[f"estimate_{m}"] = time.perf_counter() - t
        return est

    def check(m: str, est: Estimate) -> Validation:
        t = time.perf_counter()
        cb = None if progress is None else (lambda k, n: progress(f"cross-validation ({m})",
                                                                   k, n))
        val = validate(machine, dataset, est, validation=validation, noise_deg=noise_deg,
                       progress=cb, loo=loo, **options)
        timings[f"validate_{m}"] = time.perf_counter() - t
        return val

    est = fit(chosen.name)
    val = check(chosen.name, est)
    est = replace(est, residuals=None)      # its Jacobian served the folds; not kept
    # What the figures show depends on nothing computed below: known here, drawn meanwhile.
    gait, attitude_errors = _report_results(machine, dataset, est, val, validation)
    if on_figures is not None:
        on_figures(FigureData(idn, est, val, gait, attitude_errors))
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
                checked = check(m, other)
                comparison[m] = (replace(other, residuals=None), checked)
            else:
                failed.append(f"comparison method {m} failed on this data: {other.message}")
        except InputError as exc:   # a comparison must not sink the calibration itself
            failed.append(f"comparison method {m} failed on this data: {exc.reason}")
    nominal = None          # every fit has started: the nominal Jacobian can go
    frame = (np.rad2deg(frame_uncertainty(machine, est)) if est.covariance is not None
             else None)
    sensor_notes, sensor_severe = sensor.calibration_notes(dataset, idn, frame)
    notes = list(est.warnings) + sensor_notes + failed
    severe = list(est.warnings) + sensor_severe
    flagged += [Reason("check", "estimate", w) for w in est.warnings]
    fit_note = _fit_warning(est)
    if fit_note:        # the verdict's fit criterion says it with its chi-square
        notes.insert(0, fit_note)
        severe.append(fit_note)
    if not est.success:
        notes.insert(0, f"{est.message}: the model is where the solver stopped, not a "
                        "calibration; do not use it")
        severe.append(notes[0])
        flagged.append(Reason("do-not-use", "convergence", f"{est.message}",
                              "a larger --max-nfev, or check the data"))
    def doubt(note: str, reason: Reason) -> None:
        """A severe note, and the verdict's reason for it."""
        notes.append(note)
        severe.append(note)
        flagged.append(reason)

    missed = int((dataset.measured & ~np.isfinite(val.predicted_in).all(axis=2)).sum())
    if missed:
        doubt(f"the calibrated model cannot reach {missed} of the measured (group, platform) "
              "configurations at their measured module displacements; the in-sample metrics "
              "leave them out",
              Reason("check", "unreachable", f"the model cannot reach {missed} measured "
                     "configurations", "check those rows", missed))
    held_measured = np.isfinite(val.heldout_measured).all(axis=2)
    if validation is None:      # leave-one-group-out never holds out reference rows
        held_measured &= ~dataset.reference[:, None]
    unpredicted = int((held_measured & ~np.isfinite(val.predicted_out).all(axis=2)).sum())
    if unpredicted:
        doubt(f"{unpredicted} held-out (group, platform) predictions failed: the refit "
              "without that group did not converge or cannot reach it; the held-out metrics "
              "leave them out, which flatters them",
              Reason("check", "unpredicted", f"{unpredicted} held-out predictions failed, "
                     "which flatters the held-out metrics", "measure more groups",
                     unpredicted))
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
        from hipcal.predict import predicted_for_dataset

        t = time.perf_counter()
        try:
            prediction = predicted_for_dataset(machine, dataset, noise_deg=noise_deg,
                                               sensor=sensor.name)
        except (InputError, SolveError) as exc:
            notes.append(f"the accuracy of this design could not be predicted: {exc.reason}")
        timings["prediction"] = time.perf_counter() - t
    if sensor_severe and not sensor.has_parameters:     # ideal sensors on IMU-shaped data
        flagged += [Reason("check", "sensor", n, "use --sensor imu") for n in sensor_severe]
    from hipcal.assess import calibration_verdict, shim_advice, two_station

    t = time.perf_counter()
    verdict = calibration_verdict(machine, dataset, validation or dataset, idn, est, val,
                                  prediction, frame, target_deg=target_deg, flagged=flagged,
                                  prior_mean=prior_mean)
    trade = two_station(machine, est.errors)
    advice = shim_advice(machine, est.errors, trade, target_deg)
    timings["verdict"] = time.perf_counter() - t
    provenance = _provenance(dataset, idn, est, val, frame)
    provenance.update(verdict=verdict.level, target_deg=float(target_deg),
                      prior_mean="zero" if prior_mean is None else "prior model")
    model = Model(machine, est.errors, provenance,
                  sensor=est.sensor_model.model_fields(est.sensor, est.sensor_values,
                                                       est.sensor_std) if est.sensor else None)
    return Calibration(machine, dataset, idn, est, val, model, comparison, validation, timings,
                       tuple(notes), frame, tuple(severe), prediction, gait, attitude_errors,
                       prior_fit=prior_fit, paper=paper_comparison(dataset), verdict=verdict,
                       target_deg=target_deg, two_station=trade, shim_advice=advice,
                       prior_mean=prior_mean)


def _fit_priors(machine: Machine, dataset: Dataset, priors: str, sensor: SensorModel,
                noise_deg: float, options: dict, timings: dict) -> PriorFit | None:
    """The ``priors`` hook of :func:`calibrate`: None, or the prior scales fitted first."""
    from hipcal.priors import PRIOR_CHOICES, fit_priors

    if priors not in PRIOR_CHOICES:
        raise InputError(f"must be one of {', '.join(PRIOR_CHOICES)}, got {priors!r}",
                         option="priors")
    if priors == "machine":
        return None
    t = time.perf_counter()
    out = fit_priors(machine, dataset, sensor=sensor, noise_deg=noise_deg,
                     **{k: v for k, v in options.items() if k == "max_nfev"})
    timings["prior_fit"] = time.perf_counter() - t
    return out


@dataclass(frozen=True, eq=False)
class PaperComparison:
    """The paper's published results, for a dataset that is the paper's Table IV (issue 11).

    Attributes
    ----------
    table_iii : dict
        Parameter name -> the paper's identified value (mm or deg, as printed); only
        the rows the paper's text holds.
    table_v : dict
        ``platform_j -> abs_max|abs_mean -> before|after -> axis -> deg``, as printed.
    groups_measured : int
        Groups the paper measured (10); its Table V is over all of them.
    groups_printed : int
        Groups Table IV prints (5): the only data hipcal has.
    """

    table_iii: dict
    table_v: dict
    groups_measured: int = 10
    groups_printed: int = 5


def paper_comparison(dataset: Dataset) -> PaperComparison | None:
    """The paper's Tables III and V when ``dataset`` is its Table IV, else None."""
    from hipcal.bundled import matches_paper, paper_tables

    if not matches_paper(dataset):
        return None
    t = paper_tables()
    return PaperComparison(dict(t["table_iii"]["values"]),
                           {k: v for k, v in t["table_v"].items() if k.startswith("platform_")})


#: scipy's stop messages in words a rig engineer reads (the raw one stays in model.json).
_SOLVER_WORDS = {
    "`ftol` termination condition is satisfied.":
        "converged: the fit stopped improving",
    "`xtol` termination condition is satisfied.":
        "converged: the parameters stopped changing",
    "`gtol` termination condition is satisfied.":
        "converged: the slope of the fit reached zero",
    "Both `ftol` and `xtol` termination conditions are satisfied.":
        "converged: the fit and the parameters stopped changing",
}


def solver_words(message: str) -> str:
    """The solver's stop message in plain words (unchanged when not one of scipy's)."""
    return _SOLVER_WORDS.get(message, message)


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


# ----------------------------------------------------------------------------------------
# what the report shows beyond the estimate: the gait check (Fig. 4, joint usage,
# :func:`hipcal.assess.gait_check`), the attitude errors (Fig. 7)


@dataclass(frozen=True, eq=False)
class AttitudeErrors:
    """Attitude errors (model prediction − measurement) per group, wrapped to [-pi, pi).

    Attributes
    ----------
    groups : ndarray, shape (K,)
        Calibration group ids.
    before, after : ndarray, shape (K, P, 3)
        Errors of the nominal and of the identified model, in-sample, rad (NaN =
        not measured).
    heldout : ndarray, shape (Kv, P, 3)
        Held-out errors of the identified model, rad.
    heldout_groups : ndarray, shape (Kv,)
        Their group ids.
    """

    groups: np.ndarray
    before: np.ndarray
    after: np.ndarray
    heldout: np.ndarray
    heldout_groups: np.ndarray


def _report_results(machine: Machine, dataset: Dataset, est: Estimate, val: Validation,
                    validation: Dataset | None) -> tuple[GaitCheck, AttitudeErrors]:
    """The gait check and the attitude errors the report shows (Fig. 4, joint usage, Fig. 7)."""
    from hipcal.transforms import wrap_angle

    logo = val.heldout == "leave-one-group-out"
    errors = AttitudeErrors(
        dataset.group, wrap_angle(val.predicted_nominal - dataset.attitudes),
        wrap_angle(val.predicted_in - dataset.attitudes),
        wrap_angle(val.predicted_out - val.heldout_measured),
        dataset.group if logo or validation is None else validation.group)
    return gait_check(machine, est.errors), errors


@dataclass(frozen=True, eq=False)
class FigureData:
    """What the report's figures show, handed to ``calibrate(on_figures=...)`` before the
    calibration ends (:func:`hipcal.report.sections.figures` takes it as it takes a
    :class:`Calibration`: the attributes of the same names hold the same objects).

    Attributes
    ----------
    identifiability : Identifiability
        The spectrum and the classes of Fig. 6.
    estimate : Estimate
        The chosen method's estimate (Fig. 6).
    validation : Validation
        Its validation (the held-out kind named in Fig. 7).
    gait : GaitCheck
        Fig. 4 and the joint usage.
    attitude_errors : AttitudeErrors
        Fig. 7.
    """

    identifiability: Identifiability
    estimate: Estimate
    validation: Validation
    gait: GaitCheck | None
    attitude_errors: AttitudeErrors | None
