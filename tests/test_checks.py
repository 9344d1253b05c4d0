"""The one integer check (`checks.check_int`) and the callers that use it."""

import re

import numpy as np
import pytest

import discount_jax as dj
from discount_jax import checks, evaluate, experiment, report, results


@pytest.mark.parametrize("value", [0, 3, np.int32(3), np.int64(0)])
def test_an_integer_at_or_above_the_minimum_passes_as_an_int(value):
    got = checks.check_int("n", value, minimum=0)
    assert got == value and type(got) is int


@pytest.mark.parametrize("value", [-1, True, False, 1.0, "1", None, np.float32(1.0), np.bool_(True)])
def test_anything_else_is_refused_naming_the_value_and_what_is_allowed(value):
    with pytest.raises(ValueError, match="^" + re.escape(f"n must be an integer >= 0, got {value!r}") + "$"):
        checks.check_int("n", value, minimum=0)
    assert not checks.is_int(value, 0)


def test_allowed_says_more_in_parentheses():
    with pytest.raises(ValueError, match=r"^start_pool must be an integer >= 0 \(0: no pool\), got -1$"):
        checks.check_int("start_pool", -1, minimum=0, allowed="0: no pool")


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda v: dj.StaticConfig(task="probe", total_steps=2048, epochs=v), "epochs"),
        (lambda v: dj.make_env("probe", time_limit=v), "time_limit"),
        (lambda v: dj.make_env("probe", flip_t0=v), "flip_t0"),
        (lambda v: experiment.with_options(experiment.SCALES["tiny"], envs_per_run=v), "envs_per_run"),
        (lambda v: results.thin_iterations(None, v), "points"),
        (lambda v: report.build_report([], reps=v), "reps"),
        (lambda v: evaluate.make_evaluator(dj.StaticConfig(task="probe", total_steps=2048), num_envs=v), "num_envs"),
    ],
)
def test_every_caller_refuses_a_bool_with_the_one_message(call, name):
    with pytest.raises(ValueError, match=rf"{name}.* must be an integer >= \d+.*, got True"):
        call(True)
