"""Bundled example datasets (what ``hipcal calibrate`` runs on without arguments).

``gait``: a simulated machine (errors drawn from the priors, seed 2024) measured
on the ``iso14242-paper`` gait at t = 0, 0.1, ..., 0.9 s, both platforms,
5 repeats, the default noise (0.003 deg, 0.001 mm). Its truth is bundled too.

``paper``: the paper's own measurements: Table IV groups 1-5, measured attitudes
of both platforms, with the module displacements of the nominal IK of the
Table IV theoretical attitudes (what the controller commanded). Only 30 scalar
measurements exist there.

Regenerate the files with ``python -m hipcal.bundled``; a test checks that the
bundled files equal what this module makes.
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hipcal.errors import InputError

if TYPE_CHECKING:
    from hipcal.data import Dataset
    from hipcal.simulate import Simulation

# The pipeline modules are imported by the functions that run them: `hipcal calibrate`
# reads EXAMPLES and example_path at start-up (issue 13, cold start).

__all__ = ["EXAMPLES", "example_path", "make_gait_example", "paper_rows", "write_examples",
           "paper_tables", "matches_paper", "PAPER_MATCH_DEG"]

#: Example name -> (dataset file, description).
EXAMPLES = {
    "gait": ("example_gait.csv", "simulated machine, iso14242-paper gait, 10 groups, "
                                 "both platforms, 5 repeats"),
    "paper": ("paper_table_iv.csv", "the paper's Table IV measurements, groups 1-5, both "
                                    "platforms (30 scalar measurements)"),
}
GAIT_TRUTH = "example_gait_truth.json"
GAIT_SEED = 2024
PAPER_NOTE = ("this is the paper's own data: Table IV prints groups 1-5 only, so just 30 "
              "scalar attitude measurements (5 groups x 2 platforms x 3 angles) exist for "
              "123 parameters; module displacements are the nominal IK of the Table IV "
              "theoretical attitudes")


def example_path(name: str) -> Path:
    """Path of a bundled example dataset (``gait`` or ``paper``)."""
    if name not in EXAMPLES:
        raise InputError(f"must be one of {', '.join(EXAMPLES)}, got {name!r}", option="example")
    return Path(str(resources.files("hipcal").joinpath("examples", EXAMPLES[name][0])))


def make_gait_example() -> Simulation:
    """The simulated ``gait`` example (deterministic)."""
    from hipcal.machine import default_machine
    from hipcal.motion import poses_from_spec
    from hipcal.simulate import random_errors, simulate

    m = default_machine()
    return simulate(m, random_errors(m, GAIT_SEED), poses_from_spec("gait:10"), repeats=5,
                    seed=GAIT_SEED)


def paper_tables() -> dict:
    """The paper's Tables III, IV and V as transcribed (``examples/paper_tables.json``).

    Degrees and mm, as printed; see the file's ``about`` for what each table holds.
    """
    text = resources.files("hipcal").joinpath("examples/paper_tables.json").read_text("utf-8")
    return json.loads(text)


#: Largest difference of a measured attitude from the paper's Table IV, deg, for a dataset
#: to count as the paper's data (the table prints 3-4 significant figures).
PAPER_MATCH_DEG = 5e-3


def matches_paper(dataset: Dataset) -> bool:
    """True when ``dataset`` holds the paper's Table IV measurements (issue 11).

    The bundled ``--example paper`` file, or any dataset with the 5 printed groups
    of both platforms whose measured (group-mean) attitudes equal the table's
    "actual" attitudes within :data:`PAPER_MATCH_DEG`, in the table's order. The
    module displacements are not compared: they are not printed in the paper.
    """
    if dataset.n_platforms != 2 or dataset.n_groups != 5 or not dataset.measured.all():
        return False
    t4 = paper_tables()["table_iv"]
    paper = np.stack([np.array(t4[f"platform_{j}"]["actual"], dtype=float)
                      for j in (1, 2)], axis=1)
    # Wrap the difference: a 360 deg ambiguity is no difference.
    diff = (np.rad2deg(dataset.attitudes) - paper + 180.0) % 360.0 - 180.0
    return bool(np.all(np.abs(diff) <= PAPER_MATCH_DEG))


def paper_rows() -> dict:
    """Rows of the ``paper`` example, the arguments of :func:`hipcal.data.write_dataset`."""
    from hipcal.kinematics import inverse_kinematics
    from hipcal.machine import default_machine

    t4 = paper_tables()["table_iv"]
    theo = np.deg2rad(np.array(t4["platform_1"]["theoretical"], dtype=float))
    ik = inverse_kinematics(default_machine(), None, theo, platform=1)
    ik.raise_on_failure("Table IV group")
    att = np.stack([np.deg2rad(np.array(t4[f"platform_{j}"]["actual"], dtype=float))
                    for j in (1, 2)], axis=1)
    return {"modules_mm": ik.modules, "attitudes": att, "group": np.array(t4["groups"]),
            "t_s": np.array(t4["t_s_inferred"], dtype=float)}


def write_examples(folder: Path) -> None:
    """Write the example files into ``folder``."""
    from hipcal.data import write_dataset
    from hipcal.simulate import write_simulation

    write_simulation(make_gait_example(), str(folder / EXAMPLES["gait"][0]),
                     str(folder / GAIT_TRUTH))
    write_dataset(folder / EXAMPLES["paper"][0], **paper_rows())


if __name__ == "__main__":  # pragma: no cover
    write_examples(Path(__file__).parent / "examples")
