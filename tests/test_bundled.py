"""The bundled example files equal what :mod:`hipcal.bundled` regenerates."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from hipcal.bundled import EXAMPLES, GAIT_SEED, GAIT_TRUTH, example_path, write_examples
from hipcal.csvio import read_table
from hipcal.data import read_dataset
from hipcal.errors import InputError
from hipcal.machine import default_machine
from hipcal.model import read_model
from hipcal.simulate import random_errors


@pytest.fixture(scope="module")
def regenerated(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("examples")
    write_examples(folder)
    return folder


def _bundled(name: str) -> Path:
    return Path(str(resources.files("hipcal").joinpath("examples", name)))


@pytest.mark.parametrize("example", list(EXAMPLES))
def test_committed_dataset_equals_regenerated(example, regenerated):
    name = EXAMPLES[example][0]
    assert example_path(example) == _bundled(name)
    committed, fresh = read_table(example_path(example)), read_table(regenerated / name)
    assert committed.header == fresh.header
    # The FK solver's last bits may change (it stops at 1e-9 mm): equal to 1e-8 in the
    # file's units (mm, deg), far below any noise in the data, else the file is stale.
    for col in committed.header:
        np.testing.assert_allclose(committed.column(col, allow_empty=True),
                                   fresh.column(col, allow_empty=True), rtol=0, atol=1e-8,
                                   err_msg=f"{name} is stale: run python -m hipcal.bundled")


def test_committed_truth_equals_regenerated(regenerated):
    committed = read_model(_bundled(GAIT_TRUTH))
    fresh = read_model(regenerated / GAIT_TRUTH)
    assert committed.errors.names == fresh.errors.names
    np.testing.assert_array_equal(committed.errors.values, fresh.errors.values)
    assert committed.machine == fresh.machine == default_machine()
    # ... and it is the documented draw from the priors
    np.testing.assert_allclose(committed.errors.values,
                               random_errors(default_machine(), GAIT_SEED).values,
                               rtol=1e-12, atol=1e-15)


def test_gait_example_is_what_the_docs_say():
    ds = read_dataset(example_path("gait"), 2)
    assert ds.n_groups == 10
    np.testing.assert_array_equal(ds.repeats, 5)
    assert ds.measured.all()
    lo, hi = ds.repeatability_range_deg()
    assert 0 < lo < hi < 0.02
    truth = read_model(_bundled(GAIT_TRUTH))
    assert truth.simulation["repeats"] == 5
    assert truth.simulation["noise_deg"] == 0.003


def test_paper_example_is_table_iv_groups_1_to_5():
    ds = read_dataset(example_path("paper"), 2)
    assert ds.n_groups == 5
    assert ds.group.tolist() == [1, 2, 3, 4, 5]
    assert ds.measured.all()
    assert 3 * int(ds.measured.sum()) == 30
    np.testing.assert_array_equal(ds.repeats, 1)


def test_unknown_example():
    with pytest.raises(InputError, match="^example must be one of"):
        example_path("nope")
