"""Sub-command ``adjust``: platform-2 slider shims for two stations (issue 14)."""

from __future__ import annotations

import argparse
from pathlib import Path

from hipcal.cli.common import Command, add_gait_options, trajectory_period
from hipcal.errors import InputError

__all__ = ["ADJUST"]

ADJUST_DESCRIPTION = """\
Slider shims that let one set of commands drive both platforms.

The three modules carry both platforms, so with geometric errors the shared
compromise (--platform both) leaves degrees of error. Moving the platform-2 slider
of each module by a constant shim (a spacer or a new clamp position) removes most
of it. This command finds the three shims (mm; + = the platform-2 slider moved up
its module) that minimise both platforms' attitude errors along the trajectory when
the machine is driven by --platform both commands, within the stroke.

Writes DIR/adjust.json (shims, errors before and after, sensitivity), DIR/model.json
(the model with the shims: dL_2i + u_i), DIR/adjust.md, DIR/adjust.html and a figure.
Workflow and file format: docs/adjust.md and docs/formats.md.
"""


def _configure(p: argparse.ArgumentParser) -> None:
    from hipcal.motion import GAIT_LAWS

    p.add_argument("--model", required=True, metavar="MODEL.json",
                   help="calibrated model (machine and errors in mm, deg), e.g. "
                        "hipcal-out/model.json")
    p.add_argument("--trajectory", default=GAIT_LAWS[0], metavar="LAW|FILE",
                   help=f"gait law ({', '.join(GAIT_LAWS)}) or trajectory CSV (t_s in s, "
                        "attitudes in deg) both platforms follow; default %(default)s")
    add_gait_options(p)
    p.add_argument("--weights", default="1,1,1", metavar="WA,WB,WG",
                   help="weights of the squared alpha, beta, gamma errors (default 1,1,1)")
    p.add_argument("--max-shim-mm", type=float, default=None, metavar="MM",
                   help="largest shim the slider clamps allow, mm (default: the stroke only)")
    p.add_argument("-o", "--output", "--out", dest="out", required=True, metavar="DIR",
                   help="output folder (created; a previous hipcal adjust folder is replaced)")


def _weights(text: str) -> tuple[float, float, float]:
    try:
        w = tuple(float(x) for x in text.split(","))
    except ValueError:
        w = ()
    if len(w) != 3:
        raise InputError(f"expected three numbers like 1,1,1, got {text!r}", option="weights")
    return w  # type: ignore[return-value]


def _run(args: argparse.Namespace) -> int:
    from hipcal.adjust import adjust_sliders
    from hipcal.adjust_report import write_adjustment
    from hipcal.cli.common import check_io, check_samples
    from hipcal.model import read_model
    from hipcal.motion import GAIT_LAWS, trajectory

    weights = _weights(args.weights)
    out = Path(args.out)
    inputs = {} if args.trajectory in GAIT_LAWS else {"--trajectory": args.trajectory}
    check_io(args, {}, inputs, folders={"--out": args.out})
    check_samples(args, args.trajectory)
    model = read_model(args.model)
    tr = trajectory(args.trajectory, rate_hz=args.rate_hz, cycles=args.cycles,
                    frequency_hz=args.frequency_hz)
    a = adjust_sliders(model.machine, model.errors, tr, weights=weights,
                       max_shim_mm=args.max_shim_mm, period_s=trajectory_period(tr, args))
    write_adjustment(out, model, a, source=args.model,
                     inputs=[args.model, *inputs.values()])
    print("\n".join(a.summary_lines()))
    print(f"wrote {out}/adjust.json, {out}/model.json, {out}/adjust.md, {out}/adjust.html")
    return 0


ADJUST = Command("adjust", "platform-2 slider shims so that both platforms follow one command",
                 ADJUST_DESCRIPTION, _configure, _run)
