"""Monte-Carlo check of a predicted accuracy (issue 4; SPEC §8).

:func:`monte_carlo_accuracy` simulates calibrations on a design: true machines
drawn from the priors, measured with noise (:func:`hipcal.simulate.simulate`),
estimated by ``map`` and compared with the truth over the evaluation poses, the
check of :func:`hipcal.predict.predict_accuracy`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hipcal.calibrate import fit_ratio
from hipcal.compensate import command_modules
from hipcal.design import Design, simulated_sensor
from hipcal.errors import InputError, SolveError
from hipcal.estimators import estimate
from hipcal.identify import identifiability
from hipcal.kinematics import OK, forward_kinematics, inverse_kinematics, many_small_calls
from hipcal.machine import Machine
from hipcal.names import parameter_names
from hipcal.params import ErrorParameters, prior_std
from hipcal.plan.pool import PAPER_LAW
from hipcal.plan.selection import Progress, say
from hipcal.predict import (
    DEFAULT_EVALUATION,
    EVALUATION_SEED,
    Designed,
    PoseSetAccuracy,
    evaluation_pools,
    resolve_design,
)
from hipcal.simulate import simulate
from hipcal.transforms import wrap_angle

__all__ = ["MonteCarloAccuracy", "monte_carlo_accuracy"]

#: A Monte-Carlo fit whose whitened residual RMS exceeds this is a failed fit.
_MC_MAX_FIT_RMS = 5.0


@dataclass(frozen=True, eq=False)
class MonteCarloAccuracy:
    """Attitude errors of simulated calibrations (:func:`monte_carlo_accuracy`).

    Attributes
    ----------
    evaluations : tuple of PoseSetAccuracy
        As in :class:`hipcal.predict.Prediction` (``std_deg`` None): statistics over machines and
        poses together; ``compensated_*`` from the identified model's commands run
        on the true machine.
    per_machine_compensated_rms_deg : dict of str to ndarray, shape (M, 3)
        Per evaluation set, the compensated RMS of each simulated machine.
    seeds : ndarray of int, shape (M, 2)
        Seeds of each machine's errors and of its measurement noise (all drawn).
    n_machines : int
        Calibrations that entered the statistics.
    failed : tuple of str
        Machines left out, with the reason (a true machine that cannot reach the
        design's commands, an estimate that fails, or a fit stuck in a local minimum:
        whitened residual RMS above 5, where the noise gives about 1); at most half.
    unreached : dict of str to int
        Per evaluation set, (machine, pose) cases left out because a model cannot
        reach the pose.
    time_s : float
    """

    evaluations: tuple[PoseSetAccuracy, ...]
    per_machine_compensated_rms_deg: dict[str, np.ndarray]
    seeds: np.ndarray
    n_machines: int
    failed: tuple[str, ...]
    unreached: dict[str, int]
    time_s: float

    def __getitem__(self, name: str) -> PoseSetAccuracy:
        for e in self.evaluations:
            if name in (e.name, e.name.split(" ", 1)[-1]):
                return e
        raise KeyError(name)


@many_small_calls
def monte_carlo_accuracy(machine: Machine, poses_or_modules: Design | Designed | np.ndarray, *,
                         modules: bool = False, n_machines: int = 10, seed: int = 0,
                         noise_deg: float | None = None, noise_mm: float = 0.001,
                         repeats: int | None = None, sensor: str | None = None,
                         reference: str | None = None,
                         evaluation: str | Sequence[str] = DEFAULT_EVALUATION,
                         evaluation_seed: int = EVALUATION_SEED, law: str = PAPER_LAW,
                         progress: Progress | None = None) -> MonteCarloAccuracy:
    """Simulated calibrations on a design: the check of :func:`hipcal.predict.predict_accuracy`.

    For each of ``n_machines`` true machines drawn from the priors
    (:func:`hipcal.simulate.random_errors`; with a sensor model also IMU mounts from
    their prior, a random heading and, for ``imu+tilt``, a base tilt): simulate the
    design (:func:`hipcal.simulate.simulate`), estimate by ``map``
    (:func:`hipcal.identify.estimate`), then on each evaluation set compare (a) the
    identified model's FK attitudes with the true machine's at the nominal module
    displacements and (b) the true machine's attitude under the compensated
    commands for platform 1 (:func:`hipcal.compensate.command_modules`) with the
    target.

    Parameters
    ----------
    n_machines : int
    seed : int
        Machine m draws its errors and its noise from independent streams of
        ``numpy.random.SeedSequence([seed, m])``.
    noise_mm : float
        Displacement noise of the simulation, mm (the prediction ignores it).
    progress : callable(stage, done, total), optional
        Called after each machine.
    Other parameters as :func:`hipcal.predict.predict_accuracy`.
    """
    t0 = time.perf_counter()
    design = resolve_design(machine, poses_or_modules, modules=modules, noise_deg=noise_deg,
                            repeats=repeats, sensor=sensor, reference=reference)
    if isinstance(n_machines, bool) or int(n_machines) != n_machines or n_machines < 1:
        raise InputError(f"the number of Monte-Carlo machines must be >= 1, got {n_machines}")
    noise_deg, repeats, sensor = design.noise_deg, design.repeats, design.sensor
    att = design.targets
    pools = evaluation_pools(machine, evaluation, evaluation_seed, law)
    names = parameter_names(machine.n_platforms)
    sp = prior_std(machine, names)
    P = machine.n_platforms
    pred_err: dict[str, list[np.ndarray]] = {name: [] for name, _ in pools}
    unreached: dict[str, int] = {}
    comp_err: dict[str, list[np.ndarray]] = {name: [] for name, _ in pools}
    seeds = np.array([np.random.SeedSequence([int(seed), m]).generate_state(2) for m in
                      range(int(n_machines))], dtype=np.int64)
    ident = None
    failed: list[str] = []
    for m in range(int(n_machines)):
        truth = ErrorParameters(names, sp * np.random.default_rng(int(seeds[m, 0]))
                                .standard_normal(len(names)))
        try:
            sim = simulate(machine, truth, att, noise_deg=noise_deg, noise_mm=noise_mm,
                           repeats=repeats, seed=int(seeds[m, 1]), **simulated_sensor(sensor),
                           reference=design.reference,
                           reference_sigma_deg=design.reference_sigma_deg)
            if ident is None:
                ident = identifiability(machine, sim.dataset, noise=math.radians(noise_deg),
                                        sensor=sensor)
            est = estimate(machine, sim.dataset, "map", noise_deg=noise_deg, sensor=sensor,
                           ident=ident, covariance=False, tol=1e-10)
            if not est.success:
                raise SolveError(est.message)
        except (InputError, SolveError) as exc:   # an unreachable command, no convergence
            failed.append(f"machine {m + 1}: {exc.reason}")
            say(progress, "Monte-Carlo calibrations", m + 1, int(n_machines))
            continue
        rms = fit_ratio(est)
        if rms > _MC_MAX_FIT_RMS:
            # A local minimum a lab would see in the fit: not what the prediction describes.
            failed.append(f"machine {m + 1}: the fit stopped at a whitened residual RMS of "
                          f"{rms:.3g} (noise level 1): a local minimum")
            say(progress, "Monte-Carlo calibrations", m + 1, int(n_machines))
            continue
        for name, pool in pools:
            e = np.zeros((len(pool), P, 3))
            for j in range(1, P + 1):
                guess = pool.platform_attitudes[:, j - 1]
                fk_t = forward_kinematics(machine, truth, pool.modules, platform=j, guess=guess)
                fk_e = forward_kinematics(machine, est.errors, pool.modules, platform=j,
                                          guess=guess)
                e[:, j - 1] = wrap_angle(fk_e.attitudes - fk_t.attitudes)
            pred_err[name].append(e)
            ik = inverse_kinematics(machine, est.errors, pool.attitudes, platform=1)
            cmd = command_modules(machine, est.errors, pool.attitudes[ik.status == OK],
                                  platform=1).modules
            reached = np.full_like(pool.attitudes, np.nan)
            reached[ik.status == OK] = forward_kinematics(
                machine, truth, cmd, platform=1, guess=pool.attitudes[ik.status == OK]).attitudes
            comp_err[name].append(wrap_angle(reached - pool.attitudes))
        say(progress, "Monte-Carlo calibrations", m + 1, int(n_machines))
    if len(failed) * 2 > int(n_machines):
        raise SolveError(f"{len(failed)} of {n_machines} simulated calibrations failed; "
                         f"first: {failed[0]}")
    evals = []
    per_machine = {}
    for name, pool in pools:
        pe = np.rad2deg(np.stack(pred_err[name]))                 # (M, N, P, 3)
        ce = np.rad2deg(np.stack(comp_err[name]))                 # (M, N, 3)
        evals.append(PoseSetAccuracy(
            name=name, attitudes=pool.attitudes, std_deg=None,
            rms_deg=np.sqrt(np.nanmean(pe**2, axis=(0, 1))),
            p95_deg=np.nanquantile(np.abs(pe).reshape(-1, P, 3), 0.95, axis=0),
            compensated_rms_deg=np.sqrt(np.nanmean(ce**2, axis=(0, 1))),
            compensated_p95_deg=np.nanquantile(np.abs(ce).reshape(-1, 3), 0.95, axis=0),
            n=len(pool)))
        per_machine[name] = np.sqrt(np.nanmean(ce**2, axis=1))
        unreached[name] = int((~np.isfinite(pe).all(axis=-1)).any(axis=-1).sum()
                              + (~np.isfinite(ce).all(axis=-1)).sum())
    return MonteCarloAccuracy(evaluations=tuple(evals), per_machine_compensated_rms_deg=per_machine,
                              seeds=seeds, n_machines=int(n_machines) - len(failed),
                              failed=tuple(failed), unreached=unreached,
                              time_s=time.perf_counter() - t0)
