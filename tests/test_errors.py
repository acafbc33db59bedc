"""InputError: where the message points (file, row, column, key) and what it names
(library parameter ``option``, pose ``index``)."""

from __future__ import annotations

import pytest

from hipcal.errors import InputError, SolveError


def test_message_names_file_row_column_key():
    e = InputError("expected a number, got 'x'", file="a.csv", row=3, column="L1_mm")
    assert e.message == "a.csv, row 3, column 'L1_mm': expected a number, got 'x'"
    assert str(e) == e.message and e.reason == e.detail == "expected a number, got 'x'"
    assert InputError("bad", file="m.toml", key="[geometry] l_mm").message == \
        "m.toml, key [geometry] l_mm: bad"


def test_option_starts_the_reason_with_the_parameter_name():
    e = InputError("must be > 0, got -1", option="noise_deg")
    assert e.option == "noise_deg" and e.detail == "must be > 0, got -1"
    assert e.message == e.reason == "noise_deg must be > 0, got -1"
    e = InputError("base needs 54 measurements", file="d.csv", option="method")
    assert e.message == "d.csv: method base needs 54 measurements"


@pytest.mark.parametrize("count, suffix", [(None, ""), (1, ""), (4, " (4 poses failed)")])
def test_index_names_the_pose_and_count_the_failures(count, suffix):
    e = InputError("leg 12: unreachable", index=2, count=count)
    assert e.index == 2 and e.count == count
    assert e.message == e.reason == f"pose 3: leg 12: unreachable{suffix}"
    assert InputError("leg 11: unreachable", index=0, item="target pose").message == \
        "target pose 1: leg 11: unreachable"


def test_solve_error_takes_the_same_keywords():
    e = SolveError("did not converge", index=4)
    # a failed solve is not bad input (exit 1, not 2), but it names the pose the same way
    assert not isinstance(e, InputError) and e.message == "pose 5: did not converge"
