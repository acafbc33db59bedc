"""Sub-command ``ingest``: the rig's raw logs -> a calibration dataset (issue 12)."""

from __future__ import annotations

import argparse
import sys

from hipcal.cli.common import Command, load_model
from hipcal.errors import InputError

__all__ = ["INGEST"]

INGEST_DESCRIPTION = """\
Turn the rig's raw logs into a dataset for 'hipcal calibrate'.

Inputs: the transducer log (CSV t_s,L1_mm,L2_mm,L3_mm at ~1 kHz, the platform-1 slider
positions in mm) and one log per IMU (CSV t_s and qw,qx,qy,qz or alpha_deg,beta_deg,
gamma_deg, 50-1000 Hz; dropped samples and a clock offset are expected). The
transducers are interpolated at the IMU time stamps; module velocities come from a
local quadratic fit; the samples at --groups phases of every gait cycle (or one per
dwell with --dwell-s) become groups, cycles become repeats, outliers are rejected per
group and reported; sigma_deg comes from the repeat scatter.

Clocks: the logs only show the sum of the IMU clock offset and its latency. Give the
offset if you know it (--clock-offset-ms, from a sync event) so the latency stays in
the data for --sensor imu+latency; or give the latency (--latency-ms) to find the
offset; or --align-clocks to remove both. Formats: docs/ingest.md.
"""


def _configure(p: argparse.ArgumentParser) -> None:
    p.add_argument("transducers", metavar="TRANSDUCER_LOG",
                   help="transducer log CSV (t_s in s, L1_mm, L2_mm, L3_mm in mm)")
    p.add_argument("--imu", action="append", required=True, metavar="P=FILE",
                   help="IMU log of platform P (repeat for each IMU), e.g. --imu 1=imu1.csv")
    p.add_argument("--law", default="iso14242-paper", metavar="LAW|none",
                   help="gait law whose phase 0 starts each cycle ('none': the first "
                        "transducer sample); default %(default)s")
    p.add_argument("--frequency-hz", type=float, default=1.0, metavar="HZ",
                   help="gait frequency in Hz (default %(default)g)")
    p.add_argument("--groups", type=int, default=10, metavar="N",
                   help="sample times per gait cycle (default %(default)d)")
    p.add_argument("--dwell-s", type=float, default=None, metavar="S",
                   help="static protocol: one group per dwell where every module rests for "
                        "at least S seconds (instead of gait phases)")
    clock = p.add_mutually_exclusive_group()
    clock.add_argument("--clock-offset-ms", metavar="MS|P=MS,...",
                       help="IMU clock minus transducer clock, ms (one value or per IMU)")
    clock.add_argument("--latency-ms", metavar="MS|P=MS,...",
                       help="known IMU latency, ms: the clock offset is then estimated")
    clock.add_argument("--align-clocks", action="store_true",
                       help="remove the whole apparent shift (latency included)")
    p.add_argument("--run", type=int, default=1, metavar="N",
                   help="run number written to every row (default %(default)d)")
    p.add_argument("--model", metavar="MODEL.json",
                   help="kinematics for the implied attitude rates (default: nominal; a "
                        "calibrated model makes the clock estimate sharper)")
    p.add_argument("--machine", metavar="M.toml", help="machine file (not with --model)")
    p.add_argument("-o", "--output", required=True, metavar="DATA.csv",
                   help="dataset CSV to write ('-' = standard output)")


def _run(args: argparse.Namespace) -> int:
    from hipcal.cli.common import check_io
    from hipcal.ingest import ingest, parse_per_imu

    imus: dict[int, str] = {}
    for item in args.imu:
        parsed = parse_per_imu(item, "--imu")
        if not isinstance(parsed, dict):
            raise InputError(f"expected P=FILE, got {item!r}", option="imu")
        for j, f in parsed.items():
            if j in imus:
                raise InputError(f"platform {j} given twice", option="imu")
            imus[j] = str(f)
    check_io(args, {"-o": args.output},
             {"TRANSDUCERS": args.transducers, **{f"--imu {j}": f for j, f in imus.items()}})
    model = load_model(args)
    res = ingest(
        args.transducers, imus, model=model,
        law=None if args.law.lower() == "none" else args.law,
        frequency_hz=args.frequency_hz, groups=args.groups, dwell_s=args.dwell_s,
        clock_offset_ms=(None if args.clock_offset_ms is None
                         else parse_per_imu(args.clock_offset_ms, "--clock-offset-ms")),
        latency_ms=(None if args.latency_ms is None
                    else parse_per_imu(args.latency_ms, "--latency-ms")),
        align_clocks=args.align_clocks, run=args.run)
    res.write(args.output)
    out = sys.stderr if args.output == "-" else sys.stdout
    print("\n".join(res.summary()), file=out)
    if args.output != "-":
        print(f"wrote {args.output}", file=out)
    return 0


INGEST = Command("ingest", "turn raw transducer and IMU logs into a calibration dataset",
                 INGEST_DESCRIPTION, _configure, _run)
