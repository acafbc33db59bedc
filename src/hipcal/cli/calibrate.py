"""Sub-commands of the calibration workflow: ``calibrate``, ``simulate``, ``identifiability``."""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hipcal.blas import small_algebra
from hipcal.bundled import EXAMPLES, PAPER_NOTE, example_path
from hipcal.cli.common import Command, at_rows, check_io, count_type, noise_type, seed_type
from hipcal.data import Dataset, read_dataset, write_dataset
from hipcal.errors import InputError, SolveError
from hipcal.estimators import METHODS
from hipcal.identify import DEFAULT_NOISE_DEG, Identifiability, identifiability
from hipcal.machine import Machine, machine_or_default
from hipcal.model import Model, model_json, read_model
from hipcal.motion import GAIT_LAWS, poses_from_spec
from hipcal.outputs import atomic_write_many, atomic_write_text, write_folder
from hipcal.sensor import SENSOR_MODELS, default_sensor
from hipcal.verdict import DEFAULT_TARGET_DEG

if TYPE_CHECKING:
    from hipcal.calibrate import FigureData
    from hipcal.report.workers import FigureWorkers

__all__ = ["CALIBRATE", "SIMULATE", "IDENTIFIABILITY"]

log = logging.getLogger(__name__)


class _Progress:
    """The progress line of a long stage on a terminal (``stage: done/total``), with the
    time left once a stage has run a few seconds, from its rate so far: exact
    leave-one-group-out refits take minutes on many groups (each fold a full fit)."""

    #: Seconds a stage runs before its time left is shown.
    AFTER_S = 3.0

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._first: dict[str, tuple[float, int]] = {}

    def __call__(self, stage: str, done: int, total: int) -> None:
        if not sys.stderr.isatty():
            return
        now = self._clock()
        t0, d0 = self._first.setdefault(stage, (now, done))
        line = f"{stage}: {done}/{total}"
        if done < total and done > d0 and now - t0 >= self.AFTER_S:
            left = (total - done) * (now - t0) / (done - d0)
            line += f", about {_duration(left)} left"
        end = "\n" if done == total else ""
        if done == total:
            del self._first[stage]         # a later run of the stage starts its own clock
        print(f"\r{line:<60}", end=end, file=sys.stderr, flush=True)


def _duration(seconds: float) -> str:
    if seconds < 90:
        return f"{max(1, round(seconds))} s"
    if seconds < 5400:
        return f"{round(seconds / 60)} min"
    return f"{seconds / 3600:.1f} h"


# ----------------------------------------------------------------------------------------
# calibrate

CALIBRATE_DESCRIPTION = """\
Calibrate the machine from measured attitudes (docs/calibration-guide.md): identifiability analysis,
estimation, validation in-sample and held-out, and a report.

With no DATASET, runs on the bundled example (--example gait: a simulated machine
on the iso14242-paper gait, 10 groups, both platforms, 5 repeats; --example paper:
the paper's Table IV measurements). Writes DIR/model.json (the calibrated model,
errors in mm and deg), DIR/report.md, DIR/report.html and PNG figures. The folder
is written whole or not at all; an existing folder is replaced only if it holds
nothing but files hipcal wrote (docs/errors.md).

DATASET.csv columns (header required, any order; docs/formats.md):
  required  group                               configuration id (integer)
            L1_mm,L2_mm,L3_mm                   module displacements, mm
            p1_alpha_deg,p1_beta_deg,p1_gamma_deg   platform-1 attitude, deg
  optional  p2_alpha_deg,p2_beta_deg,p2_gamma_deg   platform-2 attitude, deg
            repeat                              repeat label within a group
            t_s                                 time of the row, s
            run                                 measurement session (own IMU heading)
            reference                           1 = absolute attitude from a fixture
            sigma_deg                           attitude std of the row, deg
            v1_mm_s,v2_mm_s,v3_mm_s             module velocities, mm/s
An empty attitude cell means "not measured". Exit codes: docs/errors.md.
"""


def _configure_calibrate(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", nargs="?", metavar="DATASET.csv",
                   help="measured dataset (columns below; docs/formats.md)")
    p.add_argument("--example", choices=tuple(EXAMPLES), default=None,
                   help="bundled example to run when no DATASET is given (default gait)")
    p.add_argument("--machine", metavar="M.toml",
                   help="nominal machine file (mm, deg); default: the bundled machine")
    p.add_argument("--method", choices=METHODS, default="map",
                   help=", ".join(f"{n} ({'default: ' if n == 'map' else ''}{m.summary})"
                                  for n, m in METHODS.items()))
    p.add_argument("--validate", metavar="V.csv",
                   help="held-out dataset; default: leave-one-group-out cross-validation")
    p.add_argument("-o", "--output", "--out", dest="out", metavar="DIR", default="hipcal-out",
                   help="output folder (default hipcal-out); an existing one may hold only "
                        "files hipcal wrote (docs/errors.md)")
    p.add_argument("--noise-deg", type=noise_type, default=DEFAULT_NOISE_DEG, metavar="DEG",
                   help=f"attitude std of one measurement row, deg (default "
                        f"{DEFAULT_NOISE_DEG}), where the dataset has no sigma_deg")
    p.add_argument("--compare", default="paper",
                   help="comma-separated methods also run and validated for comparison "
                        "(default paper; 'none' for none)")
    p.add_argument("--loo", choices=("auto", "exact"), default="auto",
                   help="leave-one-group-out: auto = one linearised step per fold for map "
                        "(any --sensor) and paper with ideal sensors (fast), exact = a full "
                        "refit per fold")
    p.add_argument("--paper-iterations", type=count_type(1, 1000), default=7, metavar="N",
                   help="iterations of the paper method, 1 to 1000 (default 7, as the paper)")
    p.add_argument("--paper-lambda", metavar="X", type=float, default=1.0,
                   help="damping of the paper method in prior-scaled units (default 1)")
    p.add_argument("--force", action="store_true",
                   help="write the folder even when the model does not fit the data at all "
                        "(residual RMS over 100 times the noise), for diagnosis")
    p.add_argument("--max-nfev", metavar="N", type=int, default=200,
                   help="most residual evaluations the least-squares solver may use "
                        "(default 200); a solve that needs more is an error")
    p.add_argument("--priors", choices=("machine", "fit"), default="machine",
                   help="prior std of the error parameters: the machine file's (default), or "
                        "fit: one scale for lengths and one for angles fitted to the data "
                        "(type-II maximum likelihood), then the calibration uses them")
    p.add_argument("--target-deg", type=float, default=DEFAULT_TARGET_DEG, metavar="DEG",
                   help="the accuracy you need, RMS per axis in deg (default 0.01): the "
                        "verdict judges the design and the two-station compromise against it")
    p.add_argument("--prior-model", metavar="M.json", default=None,
                   help="start from this model (e.g. hipcal adjust's DIR/model.json after "
                        "shimming): its errors become the prior mean, so a short "
                        "verification run suffices")
    _add_sensor_option(p)


def _add_sensor_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--sensor", choices=SENSOR_MODELS, default=None,
                   help="attitude sensor model (docs/calibration-guide.md): "
                        + ", ".join(f"{n} ({m.summary})" for n, m in SENSOR_MODELS.items())
                        + ". Default: imu when the dataset has a run column or reference "
                        "rows, else ideal")


def _compare(text: str, method: str) -> tuple[str, ...]:
    if text.strip().lower() == "none":
        return ()
    out = tuple(m.strip() for m in text.split(",") if m.strip())
    bad = [m for m in out if m not in METHODS]
    if bad:
        raise InputError(f"--compare: unknown method(s) {', '.join(bad)}; known: "
                         f"{', '.join(METHODS)}")
    return tuple(dict.fromkeys(m for m in out if m != method))       # each method once


def _run_calibrate(args: argparse.Namespace) -> int:
    from hipcal.report.workers import FigureWorkers

    with FigureWorkers() as workers:    # load matplotlib while calibrating (issue 13)
        return _calibrate(args, workers)


def _submit_figures(workers: FigureWorkers) -> Callable[[FigureData], None] | None:
    """The workers start drawing the figures while the calibration goes on (issue 13)."""
    if not workers.count:
        return None

    def submit(data: FigureData) -> None:
        from hipcal.report.sections import figures

        try:
            workers.submit(figures(data)[2])
        except Exception:  # noqa: BLE001 - only a head start: the report raises it, if due
            log.debug("figures not handed over early", exc_info=True)
    return submit


def _calibrate(args: argparse.Namespace, workers: FigureWorkers) -> int:
    from hipcal.calibrate import calibrate, fit_ratio
    from hipcal.report import write_report

    if args.dataset is not None and args.example is not None:
        raise InputError("give a DATASET or --example, not both")
    if args.max_nfev < 1:
        raise InputError(f"--max-nfev must be >= 1, got {args.max_nfev}")
    out = Path(args.out)
    inputs = {"DATASET": args.dataset, "--validate": args.validate,
              "--prior-model": args.prior_model}
    check_io(args, {}, inputs, folders={"--out": args.out})
    machine = machine_or_default(args.machine)
    name = args.example or "gait"
    path = Path(args.dataset) if args.dataset is not None else example_path(name)
    dataset = read_dataset(path, machine.n_platforms)
    dropped = [c for c in dataset.ignored_columns if c.startswith("p2_")]
    if dropped:
        print(f"hipcal: note: {path}: the machine has one platform; ignoring "
              f"{', '.join(dropped)}", file=sys.stderr)
    validation = read_dataset(args.validate, machine.n_platforms) if args.validate else None
    prior_model = None
    if args.prior_model is not None:
        prior_model = read_model(args.prior_model)
        if prior_model.machine.n_platforms != machine.n_platforms:
            raise InputError(f"the prior model has {prior_model.machine.n_platforms} "
                             f"platform(s), the machine {machine.n_platforms}",
                             file=args.prior_model)
    # One BLAS thread for 123 x 123 algebra (calibrate() itself runs its hundreds of
    # small IK/FK calls compiled: hipcal.backend.many_small_calls). scipy brings its own
    # OpenBLAS, which the limit reaches only if it is loaded first: imported here, after
    # the figure workers were forked (loaded within the block, it ran on 2 threads: 0.3 s);
    # scipy.optimize too, which every run uses, so that the report's stage timings are
    # the stages' and not the imports'.
    import scipy.linalg  # noqa: F401
    import scipy.optimize  # noqa: F401

    with small_algebra():
        cal = calibrate(machine, dataset, method=args.method, validation=validation,
                        target_deg=args.target_deg, prior_model=prior_model,
                        noise_deg=args.noise_deg, compare=_compare(args.compare, args.method),
                        progress=_Progress(), paper_iterations=args.paper_iterations,
                        paper_lambda=args.paper_lambda, sensor=args.sensor,
                        max_nfev=args.max_nfev, priors=args.priors, loo=args.loo,
                        on_figures=_submit_figures(workers))
    import dataclasses

    if args.dataset is None and name == "paper":
        cal = dataclasses.replace(cal, notes=(PAPER_NOTE,) + cal.notes)
    if cal.shim_advice is not None:      # name the folder this run writes, not "DIR"
        cal = dataclasses.replace(cal, shim_advice=dataclasses.replace(
            cal.shim_advice, action=cal.shim_advice.action.replace(
                "DIR/model.json", f"{out}/model.json")))

    if not cal.estimate.success and not args.force:
        raise SolveError(f"{cal.estimate.message}; nothing written (a larger --max-nfev may "
                         "help; --force writes the report for diagnosis)", file=str(path))
    if not cal.usable and not args.force:
        # A model that misses its own data by orders of magnitude must never reach a
        # controller by accident: nothing is written unless the user insists.
        raise InputError(f"the calibrated model does not fit the data (in-sample residual RMS "
                         f"{fit_ratio(cal.estimate):.0f} times the noise): wrong units or "
                         "columns, a wrong machine file, or IMU headings/mounts with --sensor "
                         "ideal? Nothing written; --force writes the report for diagnosis",
                         file=str(path))

    def write(tmp: Path) -> None:
        atomic_write_text(tmp / "model.json", model_json(cal.model))
        write_report(cal, tmp, workers=workers)   # report.md, .html, figures, summary.json

    write_folder(out, write, inputs=[v for v in (*inputs.values(), args.machine) if v])
    print("\n".join(cal.summary_lines()))
    if not cal.usable:
        print(f"hipcal: warning: the model does not fit the data; {out}/model.json is for "
              "diagnosis only, do not load it into a controller", file=sys.stderr)
    print(f"wrote {out}/model.json, {out}/summary.json, {out}/report.md, {out}/report.html "
          "and figures")
    return 0


# ----------------------------------------------------------------------------------------
# simulate

SIMULATE_DESCRIPTION = """\
Simulate a measured dataset from a known machine (docs/calibration-guide.md) and write it with its
truth model. The controller commands the nominal IK of the target attitudes; the
true machine reaches the attitudes its FK gives; every repeat adds attitude noise
(deg) and displacement noise (mm).

Pose sets: gait:K (the gait law at t = 0, 1/K, ..., (K-1)/K s), random:K (uniform in
the workspace box), or a trajectory CSV (t_s, alpha_deg, beta_deg, gamma_deg).

--dynamic measures while the machine runs the gait at 1 Hz (docs/formats.md): the K gait
samples are the groups, each repeat is one cycle (t_s), the rows carry the commanded
module velocities (v1_mm_s, v2_mm_s, v3_mm_s) and each IMU reports the attitude of
t - its latency (--latency-ms).
"""


def _configure_simulate(p: argparse.ArgumentParser) -> None:
    p.add_argument("--machine", metavar="M.toml",
                   help="nominal machine file (mm, deg); default: the bundled machine")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--errors", metavar="MODEL.json",
                     help="true error vector: a model file (docs/formats.md, mm and deg)")
    src.add_argument("--random-errors", action="store_true",
                     help="draw the true errors from the priors (0.5 mm, 0.2 deg by default)")
    p.add_argument("--poses", default="gait:10",
                   help="pose set: gait:K, random:K or FILE.csv (default gait:10)")
    p.add_argument("--law", choices=GAIT_LAWS, default="iso14242-paper",
                   help="gait law for gait:K (default iso14242-paper)")
    p.add_argument("--noise-deg", metavar="DEG", type=float, default=0.003,
                   help="attitude noise std per angle and row, deg (default 0.003)")
    p.add_argument("--noise-mm", metavar="MM", type=float, default=0.001,
                   help="displacement noise std per module and row, mm (default 0.001)")
    p.add_argument("--repeats", metavar="N", type=int, default=1, help="rows per group (default 1)")
    p.add_argument("--seed", metavar="N", type=seed_type, default=0,
                   help="seed of the random errors, random poses and noise; three independent "
                        "streams are derived from it (numpy SeedSequence.spawn; default 0)")
    p.add_argument("--platforms", default=None,
                   help="platforms carrying a sensor, e.g. 1 or 1,2 (default all)")
    g = p.add_argument_group("attitude sensors (docs/calibration-guide.md)")
    g.add_argument("--imu-mount-deg", metavar="DEG", type=float, default=0.0,
                   help="std of each IMU mount angle, drawn once per IMU, deg (default 0)")
    g.add_argument("--runs", metavar="N", type=int, default=None,
                   help="split the groups into N runs, each with a random IMU heading "
                        "(writes a run column)")
    g.add_argument("--drift-deg-per-s", metavar="DEG_S", type=float, default=0.0,
                   help="std of the heading drift per run and IMU, deg/s (writes t_s)")
    g.add_argument("--base-tilt-deg", metavar="DEG", type=float, default=0.0,
                   help="std of the two base tilt angles, deg")
    g.add_argument("--reference", choices=("home",), default=None,
                   help="add one reference row per platform at the home pose (absolute "
                        "attitude, e.g. from a fixture)")
    g.add_argument("--reference-sigma-deg", metavar="DEG", type=float, default=0.01,
                   help="attitude std of the reference rows, deg (default 0.01)")
    g.add_argument("--dynamic", action="store_true",
                   help="measure while running the gait at 1 Hz: --poses gait:K gives K "
                        "phases per cycle, --repeats cycles; writes t_s and velocities")
    g.add_argument("--latency-ms", metavar="P1[,P2]", default=None,
                   help="with --dynamic: IMU latency, ms (one value for all IMUs, or one "
                        "per platform)")
    p.add_argument("-o", "--output", metavar="DATA.csv", required=True,
                   help="dataset to write (docs/formats.md)")
    p.add_argument("--truth", metavar="TRUTH.json",
                   help="truth model to write (default: DATA-truth.json beside the dataset)")


def _platform_list(text: str | None, machine: Machine) -> tuple[int, ...] | None:
    if text is None:
        return None
    try:
        out = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise InputError(f"--platforms: expected e.g. 1 or 1,2, got {text!r}") from None
    if not out or any(j not in range(1, machine.n_platforms + 1) for j in out):
        raise InputError(f"--platforms: the machine has platforms 1..{machine.n_platforms}, "
                         f"got {text!r}")
    return out


def _latency_list(text: str | None) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        return tuple(float(x) for x in text.split(","))
    except ValueError:
        raise InputError(f"--latency-ms: expected e.g. 4 or 4,6.5 (ms), got {text!r}") \
            from None


def _run_simulate(args: argparse.Namespace) -> int:
    from hipcal.simulate import random_errors, simulate

    # Independent streams for the true errors, the random poses and the noise, all from
    # --seed (one seed for all three would correlate them).
    out = Path(args.output)
    truth_path = Path(args.truth) if args.truth else out.with_name(out.stem + "-truth.json")
    check_io(args, {"-o": args.output, "--truth": str(truth_path)},
             {"--poses": args.poses} if args.poses.lower().endswith(".csv") else {})
    error_seed, pose_seed, noise_seed = np.random.SeedSequence(args.seed).spawn(3)
    if args.errors is not None:
        if args.machine is not None:
            raise InputError("--machine cannot be combined with --errors: the model file names "
                             "its machine (or means the bundled one)")
        truth = read_model(args.errors)
        machine, errors = truth.machine, truth.errors
    else:
        machine = machine_or_default(args.machine)
        errors = random_errors(machine, error_seed)
    with _poses_file(args.poses):
        targets = poses_from_spec(args.poses, law=args.law, seed=pose_seed)
        targets, reference = _plan_references(args.poses, targets, args.reference)
        sim = simulate(machine, errors, targets, noise_deg=args.noise_deg,
                       noise_mm=args.noise_mm,
                       repeats=args.repeats, seed=noise_seed,
                       platforms=_platform_list(args.platforms, machine),
                       imu_mount_deg=args.imu_mount_deg, runs=args.runs,
                       drift_deg_per_s=args.drift_deg_per_s,
                       base_tilt_deg=args.base_tilt_deg, reference=reference,
                       reference_sigma_deg=args.reference_sigma_deg,
                       dynamic=args.dynamic, law=args.law,
                       latency_ms=_latency_list(args.latency_ms))
    settings = dict(sim.settings, seed=args.seed, poses=args.poses, law=args.law,
                    errors=args.errors or "random from the priors")
    # Both files or neither: both are complete under temporary names before either rename.
    atomic_write_many({out: _dataset_bytes(sim.rows),
                       truth_path: model_json(Model(machine, errors, simulation=settings))
                       .encode("utf-8")})
    ds = sim.dataset
    n_ref = int(ds.reference.sum())
    refs = f" and {n_ref} reference row(s)" if n_ref else ""
    print(f"wrote {out}: {ds.n_groups - n_ref} groups x {args.repeats} repeats{refs}, "
          f"{machine.n_platforms} platform(s); truth in {truth_path}")
    return 0


def _plan_references(spec: str, targets: np.ndarray, reference: str | None
                     ) -> tuple[np.ndarray, str | None]:
    """A plan CSV's reference rows (``reference`` = 1, written by ``hipcal plan --reference
    home``) are reference measurements at home, not poses to command: they become
    ``--reference home`` and leave the pose set."""
    if not spec.lower().endswith(".csv"):
        return targets, reference
    from hipcal.csvio import read_table

    table = read_table(spec)
    if not table.has("reference"):
        return targets, reference
    ref = table.integer_column("reference", default=0) == 1
    if not ref.any():
        return targets, reference
    away = np.flatnonzero(ref & (np.abs(targets).max(axis=1) > 1e-9))
    if away.size:
        raise InputError("reference rows must be at the home pose (0, 0, 0): a fixture "
                         "reference elsewhere cannot be simulated", file=table.path,
                         row=table.row_number(int(away[0])))
    return targets[~ref], "home"


@contextlib.contextmanager
def _poses_file(spec: str | None) -> Iterator[None]:
    """Errors about pose k of a ``--poses FILE.csv`` named as row k of that file."""
    try:
        yield
    except InputError as exc:
        if spec is None or not spec.lower().endswith(".csv") or exc.index is None:
            raise
        raise at_rows(exc, spec) from None


def _dataset_bytes(rows: dict) -> bytes:
    """The dataset CSV :func:`hipcal.data.write_dataset` writes, as bytes."""
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "d.csv"
        write_dataset(p, **rows)
        return p.read_bytes()


# ----------------------------------------------------------------------------------------
# identifiability

IDENTIFIABILITY_DESCRIPTION = """\
What a dataset or a planned pose set can determine (docs/calibration-guide.md): rank of the
prior-scaled attitude Jacobian at the nominal machine, condition number, singular
value spectrum, base parameter set (QR with column pivoting) and a class for every
parameter (identifiable / combined with / not observable).
"""


def _configure_identifiability(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", nargs="?", metavar="DATASET.csv",
                   help="measured dataset (docs/formats.md); or use --poses")
    p.add_argument("--poses", help="planned pose set instead: gait:K, random:K or FILE.csv")
    p.add_argument("--law", choices=GAIT_LAWS, default="iso14242-paper",
                   help="gait law for gait:K (default iso14242-paper)")
    p.add_argument("--seed", metavar="N", type=seed_type, default=0,
                   help="seed for random:K (default 0)")
    p.add_argument("--machine", metavar="M.toml",
                   help="nominal machine file (mm, deg); default: the bundled machine")
    p.add_argument("--rtol", metavar="X", type=float, default=1e-7,
                   help="rank threshold relative to the largest singular value (default 1e-7)")
    p.add_argument("--noise-deg", type=noise_type, default=DEFAULT_NOISE_DEG, metavar="DEG",
                   help="attitude std of one row, deg (scales the Jacobian; default 0.003)")
    p.add_argument("--all", action="store_true", help="list the class of every parameter")
    _add_sensor_option(p)


def pose_dataset(machine: Machine, spec: str, law: str, seed: int) -> Dataset:
    """A noise-free dataset of a planned pose set at the nominal machine (both platforms)."""
    from hipcal.design import design_dataset, design_from_poses

    return design_dataset(machine, design_from_poses(
        machine, poses_from_spec(spec, law=law, seed=seed), noise_deg=DEFAULT_NOISE_DEG,
        what="target pose"))


def format_identifiability(idn: Identifiability, *, every: bool = False) -> list[str]:
    s = idn.singular_values
    lines = [idn.summary(),
             f"rank {idn.rank} of {len(idn.names)} (threshold {idn.rtol:g} x largest singular "
             f"value), condition number of the identifiable part {idn.condition:.4g}",
             "singular values (largest 5, around the rank, smallest nonzero): "
             + ", ".join(f"{x:.3g}" for x in s[:5]) + " ... "
             + ", ".join(f"{x:.3g}" for x in s[max(idn.rank - 3, 0):idn.rank + 2]),
             "base parameter set: " + ", ".join(idn.base)]
    if idn.sensor != "ideal":
        lines.append(f"sensor model {idn.sensor}:")
        lines += [f"  {n}" for n in idn.sensor_notes]
    if every:
        lines.append("class of every parameter:")
        for n, c, w in zip(idn.names, idn.classes, idn.combined_with, strict=True):
            extra = f" {', '.join(w[:6])}{' ...' if len(w) > 6 else ''}" if w else ""
            lines.append(f"  {n:10s} {c}{extra}")
    return lines


def _run_identifiability(args: argparse.Namespace) -> int:
    poses = args.poses if args.poses and args.poses.lower().endswith(".csv") else None
    check_io(args, {}, {"DATASET": args.dataset, "--poses": poses})
    machine = machine_or_default(args.machine)
    if (args.dataset is None) == (args.poses is None):
        raise InputError("give a DATASET or --poses (not both)")
    if not (math.isfinite(args.rtol) and 0 < args.rtol < 1):
        raise InputError(f"--rtol must be in (0, 1), got {args.rtol}")
    with _poses_file(poses):
        ds = (read_dataset(args.dataset, machine.n_platforms) if args.dataset is not None
              else pose_dataset(machine, args.poses, args.law, args.seed))
    sensor = args.sensor or default_sensor(ds)
    idn = identifiability(machine, ds, noise=np.deg2rad(args.noise_deg), rtol=args.rtol,
                          sensor=sensor)
    print("\n".join(format_identifiability(idn, every=args.all)))
    return 0


CALIBRATE = Command("calibrate", "calibrate from measured attitudes and write a report",
                    CALIBRATE_DESCRIPTION, _configure_calibrate, _run_calibrate)
SIMULATE = Command("simulate", "simulate a measured dataset from a known machine",
                   SIMULATE_DESCRIPTION, _configure_simulate, _run_simulate)
IDENTIFIABILITY = Command("identifiability", "what a dataset or pose set can determine",
                          IDENTIFIABILITY_DESCRIPTION, _configure_identifiability,
                          _run_identifiability)
