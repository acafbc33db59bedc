"""Time to animate one 1 Hz gait cycle at 25 frames/s to a GIF (``hipcal animate``).

Run:  python benchmarks/bench_animate.py

Not a test (pytest collects only tests/). The ``iso14242-paper`` gait, one cycle
at 1 Hz sampled at 25 frames/s (25 frames), the nominal machine, written to a GIF
in a temporary folder with :func:`hipcal.drawing.animate` (matplotlib Agg and
PillowWriter), exactly what ``hipcal animate`` does. The figure is the wall time
of the whole call: kinematics of all frames, figure set-up, rendering of every
frame and GIF encoding (numba kernels warmed up first; Python start-up and the
matplotlib import are not counted). Best of 3 runs.

Target: <= 20 s. Exit status 1 if missed.
"""

from __future__ import annotations

import math
import sys
import tempfile
import time
from pathlib import Path

from PIL import Image

from hipcal.drawing import animate
from hipcal.machine import default_machine
from hipcal.motion import gait_attitudes, sample_times

TARGET_S = 20.0
FPS = 25.0
REPEATS = 3


def main() -> int:
    machine = default_machine()
    t = sample_times(FPS, cycles=1.0, frequency_hz=1.0)
    att = gait_attitudes(t, "iso14242-paper", 1.0)
    best = math.inf
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "gait.gif"
        animate(path, machine, None, t[:2], att[:2], fps=FPS)          # warm-up
        for _ in range(REPEATS):
            t0 = time.perf_counter()
            frames = animate(path, machine, None, t, att, fps=FPS)
            best = min(best, time.perf_counter() - t0)
        with Image.open(path) as im:
            size, n_frames = im.size, im.n_frames
        kib = path.stat().st_size / 1024
    print(f"animate: one 1 Hz cycle at {FPS:g} frames/s = {frames} frames, "
          f"{size[0]} x {size[1]} px GIF ({n_frames} frames, {kib:.0f} KiB)")
    print(f"  best of {REPEATS}: {best:.2f} s ({best / frames * 1000:.0f} ms/frame); "
          f"target <= {TARGET_S:g} s: {'ok' if best <= TARGET_S else 'MISSED'}")
    return 0 if best <= TARGET_S else 1


if __name__ == "__main__":
    sys.exit(main())
