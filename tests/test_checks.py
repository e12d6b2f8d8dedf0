"""The value checks (:mod:`companion.checks`) and how the CLI names a field's flag."""

from __future__ import annotations

import argparse
import math

import numpy as np
import pytest

from companion import checks
from companion.cli import FIELD_FLAGS, arg, positive_int
from companion.errors import FieldError, flag_message


@pytest.mark.parametrize(("call", "problem"), [
    (lambda: checks.number("f", math.inf), "must be a finite number, got inf"),
    (lambda: checks.number("f", "3"), "must be a finite number, got '3'"),
    (lambda: checks.positive("f", 0, "s"), "must be > 0 s, got 0"),
    (lambda: checks.positive("f", math.nan), "must be > 0, got nan"),
    (lambda: checks.positive("f", True), "must be > 0, got True"),
    (lambda: checks.non_negative("f", -1.5), "must be >= 0, got -1.5"),
    (lambda: checks.in_range("f", 0.0, 0, 1, "s", open_lo=True), "must be in (0, 1] s, got 0.0"),
    (lambda: checks.in_range("f", 0.5, 0, 0.5, open_hi=True), "must be in [0, 0.5), got 0.5"),
    (lambda: checks.probability("f", 1.5), "must be a probability in [0, 1], got 1.5"),
    (lambda: checks.integer("f", 0, 1), "must be an integer >= 1, got 0"),
    (lambda: checks.integer("f", 65, 1, 64), "must be an integer in [1, 64], got 65"),
    (lambda: checks.integer("f", 2.0, 1), "must be an integer >= 1, got 2.0"),
    (lambda: checks.integer("f", True), "must be an integer, got True"),
    (lambda: checks.seed("f", 2**63), "must be an integer in [0, 2^63), got 9223372036854775808"),
    (lambda: checks.one_of("f", "x", ("a", "b")), "must be one of 'a', 'b', got 'x'"),
    (lambda: checks.some_of("f", ("a", "x"), ("a", "b")), "choose from a, b; got ['a', 'x']"),
    (lambda: checks.some_of("f", (), ("a", "b")), "choose from a, b; got []"),
])  # fmt: skip
def test_a_bad_value_is_a_field_error_naming_the_problem(call, problem):
    with pytest.raises(FieldError) as err:
        call()
    assert err.value.field == "f" and err.value.problem == problem


def test_a_good_value_comes_back():
    assert checks.in_range("f", np.float64(0.5), 0, 1) == 0.5
    assert checks.integer("f", np.int64(3), 1) == 3
    assert checks.some_of("f", [], ("a",), empty=True) == ()
    assert checks.seed("f", 0) == 0


def test_the_cli_names_the_flag_a_field_is_set_by():
    line = flag_message
    assert line(FieldError("min_separation", "bad")) == "--min-separation: bad"
    assert line(FieldError("avoidance.threads", "bad"), FIELD_FLAGS) == "--threads: bad"
    # set by no flag: printed as the configuration path / parameter it is
    assert line(FieldError("avoidance.horizon_s", "bad"), FIELD_FLAGS) == \
        "avoidance.horizon_s: bad"
    assert line(FieldError("SIM_WIND_SPD", "bad"), FIELD_FLAGS) == "SIM_WIND_SPD: bad"


def test_argparse_types_are_made_of_the_checks():
    assert positive_int("7") == 7
    for text, problem in (("0", "must be an integer >= 1, got 0"), ("x", "not an integer: 'x'")):
        with pytest.raises(argparse.ArgumentTypeError, match=problem):
            positive_int(text)
    fraction = arg(checks.probability)
    assert fraction("0.25") == 0.25
    with pytest.raises(argparse.ArgumentTypeError, match="not a number: 'half'"):
        fraction("half")
