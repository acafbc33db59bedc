"""Sub-command ``plan``: calibration experiment design and predicted accuracy (issue 4)."""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from hipcal.cli.common import Command, check_io, noise_type, seed_type
from hipcal.csvio import write_table
from hipcal.errors import InputError
from hipcal.identify import DEFAULT_NOISE_DEG
from hipcal.machine import Machine, machine_or_default
from hipcal.motion import GAIT_LAWS

__all__ = ["PLAN"]

PLAN_DESCRIPTION = """\
Plan the poses of a calibration experiment and predict the accuracy it gives.

Candidate poses (--pool: random:N uniform in the workspace box, gait:N samples of
the gait, or a trajectory CSV with t_s,alpha_deg,beta_deg,gamma_deg) are kept only
where both platforms are feasible at the nominal machine: every leg reachable,
every S joint within its allowable rotation (machine file, 30 deg by default),
U-joint deflection within its limit when the machine file sets one, module
displacements within the stroke and 1/cond(dL/dtheta) above the machine's minimum.
From them K poses are chosen that maximise the information of the prior-scaled
attitude Jacobian (--criterion d: log det of the posterior information, the
default; a, e, o1, o3 for comparison) by greedy selection and Fedorov exchange.

Writes the plan as CSV (group, target attitude in deg, the nominal module
displacements to command in mm; standard output unless -o) and prints the
predicted attitude error after a map calibration on it (deg, RMS and 95th
percentile per platform and angle, over workspace poses and along the gait)
beside the prediction for the paper's 10 gait samples (gait:10). The prediction is
linearised at the nominal machine: the remaining model error is the posterior
uncertainty of the error parameters, prior part included. --monte-carlo N checks
it against N simulated calibrations. When the CSV goes to standard output, the
report goes to standard error.

With a gait:N pool the report also says what measuring on the run costs
(docs/calibration-guide.md):
the poses read while the machine runs the gait at 1 Hz, a latency per IMU estimated
from the gait velocities (sensor imu+latency), against stopping at each pose (sensor
imu; latency then does not matter). --static leaves that out: the machine stops.
"""


def _configure_plan(p: argparse.ArgumentParser) -> None:
    from hipcal.design import PLAN_SENSORS
    from hipcal.plan import CRITERIA, DEFAULT_POOL

    p.add_argument("--groups", type=int, default=10, metavar="K",
                   help="number of pose groups to measure (default 10, as the paper)")
    p.add_argument("--pool", default=DEFAULT_POOL,
                   help=f"candidate poses: random:N, gait:N or FILE.csv (default {DEFAULT_POOL})")
    p.add_argument("--criterion", type=str.lower, choices=CRITERIA, default="d",
                   help="d = D-optimal (default), a = A-optimal, e = E-optimal, o1 = Borm-Menq "
                        "observability index, o3 = s_min/s_max")
    p.add_argument("--seed", metavar="N", type=seed_type, default=0,
                   help="seed of random:N pools and of tie-breaking (default 0)")
    p.add_argument("--noise-deg", type=noise_type, default=DEFAULT_NOISE_DEG, metavar="DEG",
                   help=f"attitude std of one measurement row, deg (default {DEFAULT_NOISE_DEG})")
    p.add_argument("--repeats", metavar="N", type=int, default=1,
                   help="rows measured and averaged per group (default 1)")
    p.add_argument("--law", choices=GAIT_LAWS, default="iso14242-paper",
                   help="gait law of gait:N pools (default iso14242-paper)")
    p.add_argument("--sensor", choices=PLAN_SENSORS, default="ideal",
                   help="attitude sensor model of the calibration (docs/calibration-guide.md; "
                        "default ideal, the paper's assumption): imu adds an IMU mount and "
                        "heading per platform")
    p.add_argument("--reference", choices=("home",), default=None,
                   help="add one reference row per platform at home (a fixture, std 0.01 deg)")
    p.add_argument("--static", action="store_true",
                   help="the machine stops at each pose (IMU latency does not matter); "
                        "default for a gait:N pool: also predict measuring on the run")
    p.add_argument("--monte-carlo", type=int, default=0, metavar="N",
                   help="also simulate N calibrations on random true machines to check the "
                        "prediction (default 0: none)")
    p.add_argument("--machine", metavar="M.toml",
                   help="nominal machine file (mm, deg); default: the bundled machine")
    p.add_argument("-o", "--output", metavar="PLAN.csv", default="-",
                   help="plan CSV to write ('-' = standard output, the default)")


class _Progress:
    """Progress on standard error: live on a terminal, else Monte-Carlo lines at 10 % steps."""

    def __init__(self) -> None:
        self.tty = sys.stderr.isatty()

    def __call__(self, stage: str, done: int, total: int) -> None:
        if self.tty:
            end = "\n" if done >= total else ""
            print(f"\rhipcal plan: {stage}: {done}/{total}", end=end, file=sys.stderr,
                  flush=True)
        elif stage.startswith("Monte-Carlo") and (
                done == total or done * 10 // total != (done - 1) * 10 // total):
            print(f"hipcal plan: {stage}: {done}/{total}", file=sys.stderr, flush=True)


def _triple(v: np.ndarray) -> str:
    return " ".join(f"{x:7.4f}" for x in v)


def _report(plan, pred, pred_paper, mc, mc_paper, machine: Machine, dynamic=None,
            static: bool = False) -> list[str]:
    from hipcal.plan import CRITERION_NAMES, PAPER_PLAN

    sel = plan.selection
    lines = [
        plan.pool.summary(),
        f"plan: {plan.groups} groups by criterion {sel.criterion} ({CRITERION_NAMES[sel.criterion]}"
        f"): {sel.value:.6g} (greedy {sel.greedy_value:.6g}, {sel.swaps} exchange(s) in "
        f"{sel.passes} pass(es) over {sel.starts} start(s), "
        f"{'converged' if sel.converged else 'pass limit reached'}), "
        f"{plan.time_s:.2f} s",
    ]
    if plan.reference == "home":
        lines.append(f"the plan ends with {machine.n_platforms} reference row(s) at home: a "
                     "fixture pins one platform at a time (reference = 1 in the CSV)")
    lines.append(f"predicted attitude error after a map calibration (noise {pred.noise_deg:g} "
                 f"deg, {pred.repeats} row(s) per group, sensors {pred.sensor}), deg, "
                 "alpha / beta / gamma:")
    w = 40
    lines.append(f"{'':{w}s}{'this plan':24s}  paper {PAPER_PLAN} ({pred_paper.n_groups} groups)")
    lines.append(f"{'rank / condition number':{w}s}{pred.rank:<4d}{pred.condition:<20.3g}  "
                 f"{pred_paper.rank:<4d}{pred_paper.condition:.3g}")
    lines.append(f"{'log det of the posterior information':{w}s}{pred.log_det:<24.2f}  "
                 f"{pred_paper.log_det:.2f}")
    lines.append(f"{'absolute frame std at home, platform 1':{w}s}{_triple(pred.home_std_deg[0])}"
                 f"  {_triple(pred_paper.home_std_deg[0])}")
    for e, ep in zip(pred.evaluations, pred_paper.evaluations, strict=True):
        lines.append(f"{e.name} ({e.n} feasible poses):")
        for j in range(e.rms_deg.shape[0]):
            lines.append(f"{f'  platform {j + 1} RMS':{w}s}{_triple(e.rms_deg[j])}  "
                         f"{_triple(ep.rms_deg[j])}")
            lines.append(f"{f'  platform {j + 1} 95th percentile':{w}s}{_triple(e.p95_deg[j])}  "
                         f"{_triple(ep.p95_deg[j])}")
        lines.append(f"{'  compensated platform 1 RMS':{w}s}{_triple(e.compensated_rms_deg)}  "
                     f"{_triple(ep.compensated_rms_deg)}")
        if mc is not None:
            m, mp = mc[e.name], mc_paper[e.name]
            label = f"  Monte Carlo ({mc.n_machines} machines) RMS"
            lines.append(f"{label:{w}s}{_triple(m.compensated_rms_deg)}  "
                         f"{_triple(mp.compensated_rms_deg)}")
    lines.append("note: compensated commands for platform 1 (IK of the identified model) leave, "
                 "to first order, the platform-1 prediction error")
    lines.append("note: linearised at the nominal machine; the measured poses are really where "
                 "the uncalibrated machine goes, which a badly conditioned design such as the "
                 "gait samples feels: its prediction along the gait is optimistic")
    if dynamic is not None:
        lines += dynamic.summary_lines()
    elif static:
        lines.append("note: the machine stops at each pose (--static): the IMU latency does "
                     "not matter")
    if pred.sensor == "ideal":
        lines.append("note: ideal attitude sensors assumed (IMU mount errors zero); plan with "
                     "--sensor imu --reference home to include them (docs/calibration-guide.md)")
    return lines


def _run_plan(args: argparse.Namespace) -> int:
    from hipcal.motion import poses_from_spec
    from hipcal.plan import PAPER_LAW, PAPER_PLAN, monte_carlo_accuracy, plan_poses
    from hipcal.predict import predict_accuracy

    pool = args.pool if args.pool.lower().endswith(".csv") else None
    check_io(args, {"-o": args.output}, {"--pool": pool})
    machine = machine_or_default(args.machine)
    if args.monte_carlo < 0:
        raise InputError(f"--monte-carlo must be >= 0, got {args.monte_carlo}")
    progress = _Progress()
    t0 = time.perf_counter()
    plan = plan_poses(machine, args.groups, pool=args.pool, criterion=args.criterion,
                      seed=args.seed, noise_deg=args.noise_deg, repeats=args.repeats,
                      sensor=args.sensor, reference=args.reference, law=args.law,
                      progress=progress)
    paper = poses_from_spec(PAPER_PLAN, law=PAPER_LAW)
    pred = predict_accuracy(machine, plan)
    pred_paper = predict_accuracy(machine, paper, noise_deg=plan.noise_deg,
                                  repeats=plan.repeats, sensor=plan.sensor,
                                  reference=plan.reference)
    mc = mc_paper = None
    if args.monte_carlo:
        mc = monte_carlo_accuracy(machine, plan, n_machines=args.monte_carlo, seed=args.seed,
                                  progress=lambda s, d, t: progress(f"{s} (this plan)", d, t))
        mc_paper = monte_carlo_accuracy(machine, paper, n_machines=args.monte_carlo,
                                        seed=args.seed, noise_deg=plan.noise_deg,
                                        repeats=plan.repeats, sensor=plan.sensor,
                                        reference=plan.reference,
                                        progress=lambda s, d, t: progress(
                                            f"{s} (paper {PAPER_PLAN})", d, t))
    dynamic = None
    if not args.static and args.pool.strip().lower().startswith("gait:"):
        from hipcal.predict import predict_dynamic

        dynamic = predict_dynamic(machine, plan, law=args.law, noise_deg=plan.noise_deg,
                                  repeats=plan.repeats, reference=plan.reference)
    header, cols = plan.table(machine)
    write_table(args.output, header, cols, digits=6)
    out = sys.stderr if args.output == "-" else sys.stdout
    lines = _report(plan, pred, pred_paper, mc, mc_paper, machine, dynamic, args.static)
    if args.output != "-":
        lines.append(f"wrote {args.output}: {len(cols[0])} rows "
                     f"({time.perf_counter() - t0:.1f} s)")
    print("\n".join(lines), file=out)
    return 0


PLAN = Command("plan", "plan calibration poses and predict the accuracy they give",
               PLAN_DESCRIPTION, _configure_plan, _run_plan)
