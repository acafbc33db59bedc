"""Output safety: atomic files and folders, checks before computing, signals.

Every file hipcal writes goes through :func:`atomic_write_bytes`: the data go to a
temporary file in the target's folder, named ``.NAME.hipcal-tmp-PID-XXXXXXXX``, which
is then renamed over ``NAME``. A failure, SIGINT or SIGTERM leaves the earlier file
untouched and no temporary file; a SIGKILL leaves only the recognisable temporary
file, removed by the next write of the same name (when process PID is gone).

Rules for what an output path may be (the same for every command):

- a new name or an existing regular file: written atomically (a symlink is
  followed, so the link stays and its target is replaced);
- a FIFO or a character device (``/dev/null``, a terminal), or any path that
  leads through ``/proc`` or ``/dev/fd`` (``/proc/self/fd/1``, ``/dev/stdout``):
  a stream, written directly, never replaced;
- a directory, a block device or a socket: refused (:class:`InputError`).

:func:`check_outputs` runs every check before any computation (folder exists and
is writable, by a real probe; outputs differ from the inputs and from each other,
by resolved path and by inode). :func:`write_folder` writes an output folder
(``calibrate --out DIR``) whole, replacing only files hipcal wrote there, and
recovers what an interrupted earlier run left. :func:`catch_signals` turns
SIGINT/SIGTERM into :class:`Interrupted` (exit 130/143); :func:`deferred_signals`
holds them off while a replacement is half done.

Modules: :mod:`~hipcal.outputs.files` (targets, checks, atomic writes),
:mod:`~hipcal.outputs.folders` (output folders), :mod:`~hipcal.outputs.plan` (the
outputs of one command checked together), :mod:`~hipcal.outputs.signals`.
"""

from hipcal.outputs.files import (
    TMP_TAG,
    OutputTarget,
    atomic_output,
    atomic_write_bytes,
    atomic_write_many,
    atomic_write_text,
    check_output,
    clean_stale_temps,
    output_target,
    umask,
)
from hipcal.outputs.folders import (
    CALIBRATE_FILES,
    MANIFEST,
    check_folder,
    recover_folder,
    write_folder,
)
from hipcal.outputs.plan import OutputPlan, check_outputs
from hipcal.outputs.signals import (
    Interrupted,
    catch_signals,
    deferred_signals,
    interrupted_message,
)

__all__ = ["TMP_TAG", "MANIFEST", "Interrupted", "OutputTarget", "OutputPlan",
           "output_target", "check_output", "check_outputs", "check_folder",
           "atomic_write_bytes", "atomic_write_text", "atomic_write_many", "atomic_output",
           "write_folder", "recover_folder", "clean_stale_temps", "deferred_signals",
           "catch_signals", "interrupted_message", "umask", "CALIBRATE_FILES"]
