"""What a calibration is worth: its verdict, the two-station trade-off, shim advice (issue 11, 14).

:func:`calibration_verdict` feeds the numbers one calibration produced to the
pure criteria of :mod:`hipcal.verdict`; :func:`two_station` evaluates the
identified model along the gait under ``--platform 1 | 2 | both`` commands;
:func:`shim_advice` runs :func:`hipcal.adjust.adjust_sliders` on the identified
model when the shared compromise misses the target. :func:`hipcal.calibrate.calibrate`
calls them; the report and ``summary.json`` only format what they return.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from hipcal.errors import InputError, SolveError
from hipcal.verdict import (
    Reason,
    Verdict,
    decide,
    design_reason,
    fit_reason,
    frame_reason,
    heldout_reason,
    prior_reason,
    structure_reasons,
)

if TYPE_CHECKING:
    from hipcal.data import Dataset
    from hipcal.estimators import Estimate
    from hipcal.identify import Identifiability
    from hipcal.limits import CheckResult
    from hipcal.machine import Machine
    from hipcal.params import ErrorParameters
    from hipcal.validate import Validation

__all__ = ["calibration_verdict", "determined", "heldout_rates", "TwoStation", "two_station",
           "ShimAdvice", "shim_advice", "TRADEOFF_CASES", "ADVICE_RATE_HZ", "GAIT_LAW",
           "GAIT_FREQUENCY_HZ", "GAIT_RATE_HZ", "GaitCheck", "gait_check"]

#: Command cases of the two-station trade-off: the platform the commands compensate.
TRADEOFF_CASES: tuple[str, str, str] = ("1", "2", "both")
#: Sample rate of the gait for the shim advice, Hz (one 1 Hz cycle; coarser than the
#: report's gait so the advice costs well under a second or two).
ADVICE_RATE_HZ = 25.0


def heldout_rates(machine: Machine, errors: ErrorParameters | None, dataset: Dataset
                  ) -> np.ndarray | None:
    """Attitude rate of each platform at each group, (K, P, 3) rad/s
    (:func:`hipcal.latency.attitude_rates`, at the model's FK of the measured module
    displacements, not at the IMU readings, which carry mounts and headings), or None
    when the dataset has no module velocities."""
    from hipcal.latency import attitude_rates

    if not dataset.has_velocities or dataset.velocities_mm_s is None:
        return None
    return attitude_rates(machine, errors, dataset)


def determined(idn: Identifiability, *, prior: bool = True) -> float:
    """Parameters the data determine: with priors the trace of the hat matrix,
    sum s^2 / (1 + s^2) over the whitened prior-scaled spectrum (each direction counts
    by how much the data, not the prior, fix it); without priors the rank."""
    if not prior:
        return float(idn.rank)
    s2 = np.asarray(idn.singular_values, dtype=float) ** 2
    return float(np.sum(s2 / (1.0 + s2)))


def _latency_finding(machine: Machine, dataset: Dataset, est: Estimate, val: Validation,
                     prior_mean: ErrorParameters | None) -> Reason | None:
    """The latency score test (:func:`hipcal.verdict.latency_score`) on the calibration
    fit; None without module velocities or when nothing is found."""
    from hipcal.identify import attitude_residuals
    from hipcal.params import prior_std
    from hipcal.verdict import latency_reason, latency_score

    rates = heldout_rates(machine, est.errors, dataset)
    if rates is None or not np.isfinite(rates).any():
        return None
    layout, values = est.sensor, est.sensor_values
    kw = {"noise": est.noise, "guess": val.predicted_in}
    if layout is not None and layout.size:
        kw.update(sensor=layout, sensor_values=values)
    try:
        res = attitude_residuals(machine, est.errors, dataset, **kw)
        # d r / d tau: a reading delayed by tau is the attitude tau earlier, so the model
        # with latency predicts theta - tau theta_dot; shifting the measurement by
        # + tau theta_dot is the same to first order.
        h = 1e-4
        shifted = [attitude_residuals(machine, est.errors, replace(
            dataset, attitudes=dataset.attitudes + sign * h * np.nan_to_num(rates)),
            jacobian=False, **kw).r for sign in (1.0, -1.0)]
    except (InputError, SolveError):
        return None
    c = (shifted[0] - shifted[1]) / (2 * h)
    sp = prior_std(machine, est.names)
    free = np.asarray(est.estimated, dtype=bool)
    blocks = [res.jac[:, free] * sp[free]]
    prior_rows = est.method != "base" and est.method != "paper"
    n_extra = 0
    if res.jac_sensor is not None:
        blocks.append(res.jac_sensor * layout.scale)
        n_extra = res.jac_sensor.shape[1]
    a = np.hstack(blocks)
    r = res.r
    if prior_rows:
        nf = int(free.sum())
        mean = np.zeros(len(sp)) if prior_mean is None else np.asarray(prior_mean.values) / sp
        x = np.asarray(est.errors.values)[free] / sp[free] - mean[free]
        a = np.vstack([a, np.hstack([np.eye(nf), np.zeros((nf, n_extra))])])
        r = np.concatenate([r, x])
        c = np.concatenate([c, np.zeros(nf)])
    dof = float(res.r.size) - determined(est.identifiability, prior=prior_rows) - n_extra
    return latency_reason(*latency_score(r, c, a, dof))


def calibration_verdict(machine: Machine, dataset: Dataset, heldout_data: Dataset,
                        idn: Identifiability, est: Estimate, val: Validation,
                        prediction: object | None, frame_deg: np.ndarray | None, *,
                        target_deg: float, flagged: list[Reason],
                        prior_mean: ErrorParameters | None = None) -> Verdict:
    """The verdict of one calibration from the criteria of :mod:`hipcal.verdict`.

    Parameters
    ----------
    machine, dataset, idn, est, val :
        Nominal machine, calibration data and what :func:`hipcal.calibrate.calibrate`
        computed on them.
    heldout_data : Dataset
        The data of the held-out rows (the validation set, or ``dataset`` for
        leave-one-group-out): their times, runs and module velocities.
    prediction : hipcal.predict.Prediction or None
    frame_deg : ndarray, shape (P, 3) or None
        Posterior std of the absolute platform frame, deg.
    target_deg : float
        The accuracy asked for, deg RMS per axis.
    flagged : list of Reason
        Findings of the pipeline itself (non-convergence, unreachable groups, ...).
    prior_mean : ErrorParameters, optional
        The prior mean the estimate used (``--prior-model``); default 0.
    """
    reasons: list[Reason | None] = list(flagged)
    noise_deg = math.degrees(est.noise)
    n_sensor = int(est.sensor.size) if est.sensor is not None else 0
    reasons.append(fit_reason(2.0 * est.cost, est.n_residuals,
                              determined(idn, prior=est.method != "base") + n_sensor, noise_deg))
    heldout = getattr(prediction, "heldout", None)
    if heldout is not None:
        reasons.append(heldout_reason(val.out_after.rms, heldout.rms_deg, val.out_after.n))
    if est.method != "base":        # base keeps the others at 0 by construction: no prior
        from hipcal.params import prior_std

        # All parameters: one the data do not determine stays at its prior mean anyway.
        mean = 0.0 if prior_mean is None else np.asarray(prior_mean.values, dtype=float)
        reasons.append(prior_reason(est.names, np.asarray(est.errors.values) - mean,
                                    prior_std(machine, est.names)))
    # Residual structure on the held-out residuals (measured - predicted), per platform.
    from hipcal.transforms import wrap_angle

    resid = np.rad2deg(wrap_angle(val.heldout_measured - val.predicted_out))
    rates = heldout_rates(machine, est.errors, heldout_data)
    structure: dict[str, Reason] = {}
    for j in range(resid.shape[1]):
        found = structure_reasons(
            resid[:, j], rate_deg_s=None if rates is None else np.rad2deg(rates[:, j]),
            t_s=heldout_data.t_s, run=heldout_data.run)
        for r in found:
            prev = structure.get(r.code)
            if prev is None or abs(r.value) > abs(prev.value):
                structure[r.code] = r
    score = _latency_finding(machine, dataset, est, val, prior_mean)
    if score is not None and "latency" not in structure:
        structure["latency"] = score
    # The causes first: within a level the first reason is the verdict's headline.
    reasons[len(flagged):len(flagged)] = list(structure.values())
    if prediction is not None and getattr(prediction, "evaluations", ()):
        ws = prediction.evaluations[0]
        reasons.append(design_reason(ws.compensated_rms_deg, target_deg, ws.name))
    if frame_deg is not None and est.sensor_model.has_parameters:
        has_ref = np.array([(dataset.reference & dataset.measured[:, j]).any()
                            for j in range(dataset.n_platforms)])
        reasons.append(frame_reason(frame_deg, has_ref, target_deg))
    if not est.sensor_model.has_parameters:
        reasons.append(Reason(
            "info", "sensor", "attitude sensors assumed ideal (no mount, heading or latency "
            "model): a mount rotation cannot be told from machine error",
            "with IMUs record run and reference rows and use --sensor imu"))
    return decide(reasons, target_deg)


@dataclass(frozen=True)
class TwoStation:
    """Both platforms along the gait under commands that compensate one case (deg).

    Attributes
    ----------
    law : str
        Gait law, one cycle at ``rate_hz``.
    rate_hz : float
    max_deg : dict of str to ndarray, shape (P, 3)
        Per case of :data:`TRADEOFF_CASES` (``"1"``, ``"2"``, ``"both"``) and
        ``"nominal"`` (uncompensated nominal IK), the largest absolute Euler error
        of each platform (rows) along the gait, in the identified model, deg.
    rms_deg : dict of str to ndarray, shape (P, 3)
        The RMS of the same errors, deg.
    failures : dict of str to str
        Cases that could not be computed, and why.
    """

    law: str
    rate_hz: float
    max_deg: dict[str, np.ndarray]
    rms_deg: dict[str, np.ndarray]
    failures: dict[str, str]


def two_station(machine: Machine, errors: ErrorParameters, *, law: str = "iso14242-paper",
                rate_hz: float = ADVICE_RATE_HZ) -> TwoStation | None:
    """The two-station trade-off of the identified model (None for one platform)."""
    from hipcal.compensate import command_modules
    from hipcal.kinematics import forward_kinematics
    from hipcal.motion import gait_attitudes, sample_times

    if machine.n_platforms != 2:
        return None
    att = gait_attitudes(sample_times(rate_hz, 1.0, 1.0), law, 1.0)
    mx, rms, fail = {}, {}, {}
    cases: list[tuple[str, object]] = [("nominal", None), *[(c, c) for c in TRADEOFF_CASES]]
    for name, case in cases:
        try:
            if case is None:
                mods = command_modules(machine, None, att, platform=1).modules
                reached = np.stack([forward_kinematics(machine, errors, mods, platform=j + 1)
                                    .attitudes for j in range(2)], axis=1)
                res = np.rad2deg(reached - att[:, None])
            else:
                res = command_modules(machine, errors, att,
                                      platform="both" if case == "both" else int(case)
                                      ).residual_deg()
        except (InputError, SolveError) as exc:
            fail[name] = str(exc)
            continue
        a = np.abs(res)
        with np.errstate(invalid="ignore"):
            mx[name] = np.nanmax(a, axis=0) if np.isfinite(a).any() else np.full((2, 3), np.nan)
            rms[name] = np.sqrt(np.nanmean(a ** 2, axis=0)) if np.isfinite(a).any() \
                else np.full((2, 3), np.nan)
    return TwoStation(law, rate_hz, mx, rms, fail)


@dataclass(frozen=True)
class ShimAdvice:
    """The slider-shim recommendation (``hipcal adjust``) on the identified model.

    Attributes
    ----------
    recommended : bool
        The ``both`` compromise misses by more than the target.
    shim_mm : ndarray, shape (3,) or None
        Platform-2 slider shims, mm (None when not computed).
    before_max_deg, after_max_deg, before_rms_deg, after_rms_deg : ndarray (2, 3) or None
        Both platforms along the gait under ``--platform both`` commands without and
        with the shims (identified model), deg.
    seconds : float
        Time the optimiser took, s.
    message : str
        Why it was not computed, or the optimiser's message.
    action : str
        The command to run.
    """

    recommended: bool
    shim_mm: np.ndarray | None
    before_max_deg: np.ndarray | None
    after_max_deg: np.ndarray | None
    before_rms_deg: np.ndarray | None
    after_rms_deg: np.ndarray | None
    seconds: float
    message: str
    action: str = ""


def shim_advice(machine: Machine, errors: ErrorParameters, trade: TwoStation | None,
                target_deg: float, *, model_path: str = "DIR/model.json") -> ShimAdvice | None:
    """Run :func:`hipcal.adjust.adjust_sliders` when the ``both`` compromise misses the
    target (None for a one-platform machine or when the trade-off is unknown)."""
    from hipcal.adjust import adjust_sliders
    from hipcal.motion import gait_attitudes, sample_times

    if trade is None or "both" not in trade.max_deg:
        return None
    worst = float(np.nanmax(trade.max_deg["both"]))
    action = f"run hipcal adjust --model {model_path} -o adj"
    if not worst > target_deg:
        return ShimAdvice(False, None, None, None, None, None, 0.0,
                          f"the both-platform compromise already reaches {worst:.3g} deg max")
    if not machine.adjustable_sliders:
        return ShimAdvice(False, None, None, None, None, None, 0.0,
                          "the platform-2 sliders of this machine cannot be moved")
    att = gait_attitudes(sample_times(trade.rate_hz, 1.0, 1.0), trade.law, 1.0)
    t = time.perf_counter()
    try:
        adj = adjust_sliders(machine, errors, att)
    except (InputError, SolveError) as exc:
        return ShimAdvice(True, None, None, None, None, None, time.perf_counter() - t,
                          f"the shims could not be computed: {exc}", action)
    seconds = time.perf_counter() - t
    b, a = adj.stats["both_no_shims"], adj.stats["both_with_shims"]
    return ShimAdvice(True, adj.shim_mm.copy(), b.max_deg, a.max_deg, b.rms_deg, a.rms_deg,
                      seconds, adj.message, action)


# ----------------------------------------------------------------------------------------
# the gait check the report shows (Fig. 4, joint usage); re-exported by hipcal.calibrate

#: Gait law of the gait check: one cycle at :data:`GAIT_FREQUENCY_HZ`, sampled at
#: :data:`GAIT_RATE_HZ`.
GAIT_LAW = "iso14242-paper"
GAIT_FREQUENCY_HZ = 1.0
GAIT_RATE_HZ = 100.0


@dataclass(frozen=True, eq=False)
class GaitCheck:
    """The identified model along one gait cycle: commands and their limit check (SPEC §7.6).

    Every computation that can fail has its outcome here: a value, or the reason
    it could not be made (``None`` and a ``*_failure`` message).

    Attributes
    ----------
    law : str
        Gait law (:data:`hipcal.motion.GAIT_LAWS`).
    frequency_hz, rate_hz : float
        Gait frequency and sample rate, Hz (one cycle).
    t_s : ndarray, shape (N,)
        Sample times, s.
    attitudes : ndarray, shape (N, 3)
        Desired platform attitudes (alpha, beta, gamma), rad.
    nominal : ndarray, shape (N, 3) or None
        Nominal module commands (IK of the nominal machine, platform 1), mm.
    compensated : ndarray, shape (N, 3) or None
        Commands compensated for platform 1 with the identified model, mm.
    max_correction_mm : float or None
        Largest ``|compensated - nominal|``, mm.
    platform2_miss_deg : float or None
        Two platforms: largest Euler-angle error of platform 2 on the compensated
        commands (identified model), deg; None otherwise.
    check : hipcal.limits.CheckResult or None
        Every limit along the ``checked`` commands, with the identified model.
    checked : str
        "compensated", or "nominal" when the compensation failed; "" without commands.
    nominal_failure, compensation_failure, check_failure : str or None
        Why the nominal commands, the compensated commands or the check could not
        be computed; None when they were.
    """

    law: str
    frequency_hz: float
    rate_hz: float
    t_s: np.ndarray
    attitudes: np.ndarray
    nominal: np.ndarray | None
    compensated: np.ndarray | None
    max_correction_mm: float | None
    platform2_miss_deg: float | None
    check: CheckResult | None
    checked: str
    nominal_failure: str | None = None
    compensation_failure: str | None = None
    check_failure: str | None = None


def gait_check(machine: Machine, errors: ErrorParameters | None, law: str = GAIT_LAW, *,
               frequency_hz: float = GAIT_FREQUENCY_HZ,
               rate_hz: float = GAIT_RATE_HZ) -> GaitCheck:
    """Compensated commands along one cycle of a gait law and their limit check.

    Platform 1 is compensated (:func:`hipcal.compensate.command_modules`); the
    compensated commands, or the nominal ones when compensation fails, are checked
    against every limit with the identified model
    (:func:`hipcal.limits.check_trajectory`, periodic over the cycle). Failures are
    recorded in the result, not raised.

    Parameters
    ----------
    machine : Machine
    errors : ErrorParameters or None
        Identified error vector (mm, rad); None = nominal.
    law : str
        Gait law (:data:`hipcal.motion.GAIT_LAWS`).
    frequency_hz, rate_hz : float
        Gait frequency and sample rate, Hz.

    Raises
    ------
    InputError
        Unknown law or bad frequency / rate.
    """
    from hipcal.compensate import command_modules
    from hipcal.limits import check_trajectory
    from hipcal.motion import gait_attitudes, sample_times

    t = sample_times(rate_hz, 1.0, frequency_hz)
    att = gait_attitudes(t, law, frequency_hz)
    out = {"law": law, "frequency_hz": frequency_hz, "rate_hz": rate_hz, "t_s": t,
           "attitudes": att, "nominal": None, "compensated": None, "max_correction_mm": None,
           "platform2_miss_deg": None, "check": None, "checked": ""}
    try:
        nominal = command_modules(machine, None, att, platform=1).modules
    except (InputError, SolveError) as exc:
        return GaitCheck(**out, nominal_failure=str(exc))
    out.update(nominal=nominal, checked="nominal")
    try:
        comp = command_modules(machine, errors, att, platform=1)
    except (InputError, SolveError) as exc:
        out["compensation_failure"] = str(exc)
    else:
        out.update(compensated=comp.modules, checked="compensated",
                   max_correction_mm=float(np.abs(comp.modules - nominal).max()))
        if machine.n_platforms == 2:
            out["platform2_miss_deg"] = float(np.nanmax(np.abs(comp.residual_deg()[:, 1])))
    commands = nominal if out["compensated"] is None else out["compensated"]
    try:
        out["check"] = check_trajectory(machine, errors, t, att, modules=commands,
                                        period_s=1.0 / frequency_hz)
    except (InputError, SolveError) as exc:
        out["check_failure"] = str(exc)
    return GaitCheck(**out)
