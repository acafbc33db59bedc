"""Sub-commands of the calibration workflow: ``calibrate``, ``simulate``, ``identifiability``."""

from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from hipcal.blas import small_algebra
from hipcal.bundled import EXAMPLES, PAPER_NOTE, example_path
from hipcal.cli.common import Command
from hipcal.csvio import atomic_write_text, umask
from hipcal.data import Dataset, read_dataset, write_dataset
from hipcal.errors import InputError, SolveError
from hipcal.estimators import METHODS
from hipcal.identify import DEFAULT_NOISE_DEG, Identifiability, identifiability
from hipcal.machine import Machine, machine_or_default
from hipcal.model import Model, model_json, read_model
from hipcal.motion import GAIT_LAWS, poses_from_spec
from hipcal.sensor import SENSOR_MODELS, default_sensor

__all__ = ["CALIBRATE", "SIMULATE", "IDENTIFIABILITY"]


def _progress(stage: str, done: int, total: int) -> None:
    if sys.stderr.isatty():
        end = "\n" if done == total else ""
        print(f"\r{stage}: {done}/{total}", end=end, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------------------
# calibrate

CALIBRATE_DESCRIPTION = """\
Calibrate the machine from measured attitudes (SPEC §7): identifiability analysis,
estimation, validation in-sample and held-out, and a report.

With no DATASET, runs on the bundled example (--example gait: a simulated machine
on the iso14242-paper gait, 10 groups, both platforms, 5 repeats; --example paper:
the paper's Table IV measurements). Writes DIR/model.json (the calibrated model,
errors in mm and deg), DIR/report.md, DIR/report.html and PNG figures. The folder
is written whole or not at all; an existing hipcal output folder is replaced.
"""


def _configure_calibrate(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", nargs="?", metavar="DATASET.csv",
                   help="measured dataset (SPEC §10.2: L1_mm..L3_mm, p1_alpha_deg.., deg)")
    p.add_argument("--example", choices=tuple(EXAMPLES), default=None,
                   help="bundled example to run when no DATASET is given (default gait)")
    p.add_argument("--machine", metavar="M.toml",
                   help="nominal machine file (mm, deg); default: the bundled machine")
    p.add_argument("--method", choices=METHODS, default="map",
                   help=", ".join(f"{n} ({'default: ' if n == 'map' else ''}{m.summary})"
                                  for n, m in METHODS.items()))
    p.add_argument("--validate", metavar="V.csv",
                   help="held-out dataset; default: leave-one-group-out cross-validation")
    p.add_argument("--out", metavar="DIR", default="hipcal-out",
                   help="output folder (default hipcal-out)")
    p.add_argument("--noise-deg", type=float, default=DEFAULT_NOISE_DEG,
                   help=f"attitude std of one measurement row, deg (default "
                        f"{DEFAULT_NOISE_DEG}), where the dataset has no sigma_deg")
    p.add_argument("--compare", default="paper",
                   help="comma-separated methods also run and validated for comparison "
                        "(default paper; 'none' for none)")
    p.add_argument("--loo", choices=("auto", "exact"), default="auto",
                   help="leave-one-group-out: auto = one linearised step per fold for map "
                        "and paper with ideal sensors (fast), exact = a full refit per fold")
    p.add_argument("--paper-iterations", type=int, default=7,
                   help="iterations of the paper method (default 7, as the paper)")
    p.add_argument("--paper-lambda", type=float, default=1.0,
                   help="damping of the paper method in prior-scaled units (default 1)")
    p.add_argument("--force", action="store_true",
                   help="write the folder even when the model does not fit the data at all "
                        "(residual RMS over 100 times the noise), for diagnosis")
    p.add_argument("--max-nfev", type=int, default=200,
                   help="most residual evaluations the least-squares solver may use "
                        "(default 200); a solve that needs more is an error")
    _add_sensor_option(p)


def _add_sensor_option(p: argparse.ArgumentParser) -> None:
    p.add_argument("--sensor", choices=SENSOR_MODELS, default=None,
                   help="attitude sensor model (SPEC §7.7): "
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
    return tuple(m for m in out if m != method)


def _check_out_dir(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise InputError("exists and is not a folder", file=str(out))
    if out.is_dir() and any(out.iterdir()) and not (out / "report.md").exists():
        raise InputError("exists, is not empty and is not a hipcal output folder "
                         "(no report.md); choose another --out", file=str(out))
    parent = out.resolve().parent
    if not parent.is_dir():
        raise InputError("folder does not exist", file=str(parent))


def write_folder(out: Path, write: Callable[[Path], None]) -> None:
    """Run ``write(tmp_dir)`` and put the result at ``out`` in one rename.

    A failure leaves no partial folder and any earlier ``out`` untouched.
    """
    parent = out.resolve().parent
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=parent))
    try:
        os.chmod(tmp, 0o777 & ~umask())   # mkdtemp makes 0700; give the usual mode
        write(tmp)
        old = None
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=parent))
            os.replace(out, old / out.name)
        os.replace(tmp, out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _run_calibrate(args: argparse.Namespace) -> int:
    from hipcal.calibrate import calibrate, fit_ratio
    from hipcal.report import write_report

    if args.dataset is not None and args.example is not None:
        raise InputError("give a DATASET or --example, not both")
    if args.max_nfev < 1:
        raise InputError(f"--max-nfev must be >= 1, got {args.max_nfev}")
    machine = machine_or_default(args.machine)
    name = args.example or "gait"
    path = Path(args.dataset) if args.dataset is not None else example_path(name)
    dataset = read_dataset(path, machine.n_platforms)
    dropped = [c for c in dataset.ignored_columns if c.startswith("p2_")]
    if dropped:
        print(f"hipcal: note: {path}: the machine has one platform; ignoring "
              f"{', '.join(dropped)}", file=sys.stderr)
    validation = read_dataset(args.validate, machine.n_platforms) if args.validate else None
    out = Path(args.out)
    _check_out_dir(out)
    with small_algebra():       # one BLAS thread for 123 x 123 algebra (issue 13)
        cal = calibrate(machine, dataset, method=args.method, validation=validation,
                        noise_deg=args.noise_deg, compare=_compare(args.compare, args.method),
                        progress=_progress, paper_iterations=args.paper_iterations,
                        paper_lambda=args.paper_lambda, sensor=args.sensor,
                        max_nfev=args.max_nfev, loo=args.loo)
    if args.dataset is None and name == "paper":
        import dataclasses

        cal = dataclasses.replace(cal, notes=(PAPER_NOTE,) + cal.notes)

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
        write_report(cal, tmp)

    write_folder(out, write)
    print("\n".join(cal.summary_lines()))
    if not cal.usable:
        print(f"hipcal: warning: the model does not fit the data; {out}/model.json is for "
              "diagnosis only, do not load it into a controller", file=sys.stderr)
    print(f"wrote {out}/model.json, {out}/report.md, {out}/report.html and figures")
    return 0


# ----------------------------------------------------------------------------------------
# simulate

SIMULATE_DESCRIPTION = """\
Simulate a measured dataset from a known machine (SPEC §8) and write it with its
truth model. The controller commands the nominal IK of the target attitudes; the
true machine reaches the attitudes its FK gives; every repeat adds attitude noise
(deg) and displacement noise (mm).

Pose sets: gait:K (the gait law at t = 0, 1/K, ..., (K-1)/K s), random:K (uniform in
the workspace box), or a trajectory CSV (t_s, alpha_deg, beta_deg, gamma_deg).
"""


def _configure_simulate(p: argparse.ArgumentParser) -> None:
    p.add_argument("--machine", metavar="M.toml",
                   help="nominal machine file (mm, deg); default: the bundled machine")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--errors", metavar="MODEL.json",
                     help="true error vector: a model file (SPEC §10.3, mm and deg)")
    src.add_argument("--random-errors", action="store_true",
                     help="draw the true errors from the priors (0.5 mm, 0.2 deg by default)")
    p.add_argument("--poses", default="gait:10",
                   help="pose set: gait:K, random:K or FILE.csv (default gait:10)")
    p.add_argument("--law", choices=GAIT_LAWS, default="iso14242-paper",
                   help="gait law for gait:K (default iso14242-paper)")
    p.add_argument("--noise-deg", type=float, default=0.003,
                   help="attitude noise std per angle and row, deg (default 0.003)")
    p.add_argument("--noise-mm", type=float, default=0.001,
                   help="displacement noise std per module and row, mm (default 0.001)")
    p.add_argument("--repeats", type=int, default=1, help="rows per group (default 1)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the random errors, random poses and noise; three independent "
                        "streams are derived from it (numpy SeedSequence.spawn; default 0)")
    p.add_argument("--platforms", default=None,
                   help="platforms carrying a sensor, e.g. 1 or 1,2 (default all)")
    g = p.add_argument_group("attitude sensors (SPEC §7.7)")
    g.add_argument("--imu-mount-deg", type=float, default=0.0,
                   help="std of each IMU mount angle, drawn once per IMU, deg (default 0)")
    g.add_argument("--runs", type=int, default=None,
                   help="split the groups into N runs, each with a random IMU heading "
                        "(writes a run column)")
    g.add_argument("--drift-deg-per-s", type=float, default=0.0,
                   help="std of the heading drift per run and IMU, deg/s (writes t_s)")
    g.add_argument("--base-tilt-deg", type=float, default=0.0,
                   help="std of the two base tilt angles, deg")
    g.add_argument("--reference", choices=("home",), default=None,
                   help="add one reference row per platform at the home pose (absolute "
                        "attitude, e.g. from a fixture)")
    g.add_argument("--reference-sigma-deg", type=float, default=0.01,
                   help="attitude std of the reference rows, deg (default 0.01)")
    p.add_argument("-o", "--output", metavar="DATA.csv", required=True,
                   help="dataset to write (SPEC §10.2)")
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


def _run_simulate(args: argparse.Namespace) -> int:
    from hipcal.simulate import random_errors, simulate

    # Independent streams for the true errors, the random poses and the noise, all from
    # --seed (one seed for all three would correlate them).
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
    out = Path(args.output)
    truth_path = Path(args.truth) if args.truth else out.with_name(out.stem + "-truth.json")
    for p in (out, truth_path):
        if p.is_dir() or not p.resolve().parent.is_dir():
            raise InputError("not a writable file path", file=str(p))
    targets = poses_from_spec(args.poses, law=args.law, seed=pose_seed)
    sim = simulate(machine, errors, targets, noise_deg=args.noise_deg, noise_mm=args.noise_mm,
                   repeats=args.repeats, seed=noise_seed,
                   platforms=_platform_list(args.platforms, machine),
                   imu_mount_deg=args.imu_mount_deg, runs=args.runs,
                   drift_deg_per_s=args.drift_deg_per_s, base_tilt_deg=args.base_tilt_deg,
                   reference=args.reference, reference_sigma_deg=args.reference_sigma_deg)
    settings = dict(sim.settings, seed=args.seed, poses=args.poses, law=args.law,
                    errors=args.errors or "random from the priors")
    # Both files or neither: the dataset goes first through a temporary name.
    tmp = out.with_name(f".{out.name}.tmp")
    try:
        write_dataset(tmp, **sim.rows)
        atomic_write_text(truth_path, model_json(Model(machine, errors, simulation=settings)))
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            tmp.unlink()
    ds = sim.dataset
    print(f"wrote {out}: {ds.n_groups} groups x {args.repeats} repeats, "
          f"{machine.n_platforms} platform(s); truth in {truth_path}")
    return 0


# ----------------------------------------------------------------------------------------
# identifiability

IDENTIFIABILITY_DESCRIPTION = """\
What a dataset or a planned pose set can determine (SPEC §7.3): rank of the
prior-scaled attitude Jacobian at the nominal machine, condition number, singular
value spectrum, base parameter set (QR with column pivoting) and a class for every
parameter (identifiable / combined with / not observable).
"""


def _configure_identifiability(p: argparse.ArgumentParser) -> None:
    p.add_argument("dataset", nargs="?", metavar="DATASET.csv",
                   help="measured dataset (SPEC §10.2); or use --poses")
    p.add_argument("--poses", help="planned pose set instead: gait:K, random:K or FILE.csv")
    p.add_argument("--law", choices=GAIT_LAWS, default="iso14242-paper",
                   help="gait law for gait:K (default iso14242-paper)")
    p.add_argument("--seed", type=int, default=0, help="seed for random:K (default 0)")
    p.add_argument("--machine", metavar="M.toml",
                   help="nominal machine file (mm, deg); default: the bundled machine")
    p.add_argument("--rtol", type=float, default=1e-7,
                   help="rank threshold relative to the largest singular value (default 1e-7)")
    p.add_argument("--noise-deg", type=float, default=DEFAULT_NOISE_DEG,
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
    machine = machine_or_default(args.machine)
    if (args.dataset is None) == (args.poses is None):
        raise InputError("give a DATASET or --poses (not both)")
    if not (math.isfinite(args.rtol) and 0 < args.rtol < 1):
        raise InputError(f"--rtol must be in (0, 1), got {args.rtol}")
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
