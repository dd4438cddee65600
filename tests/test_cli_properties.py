"""Property: whatever value a user gives a config field or a task keyword, ``hatrl train`` either trains or fails
with one line on stderr (exit 2; 3 for a run that diverges) and leaves no directory behind.

The values are what hostile users type: NaN, infinities, negatives, zero, huge and tiny numbers, wrong types,
wrong lengths, empty strings. Sizes are kept small (a huge --steps or network is a valid, merely slow request),
and the examples bounded so the file runs in well under a minute. Run with ``-s`` for the tally of outcomes.
"""

from __future__ import annotations

import contextlib
import dataclasses
import inspect
import io
import json
import math
import tempfile
from collections import Counter
from pathlib import Path

import pytest
import torch
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from hatrl.cli import _flag, main
from hatrl.config import PPOConfig, TrainConfig
from hatrl.envs import TASKS
from hatrl.envs.catalog import task_class
from hatrl.runs import CHECKPOINT

BASE = ["--task", "InvertedPendulum-v5", "--steps", "64", "--n-steps", "64", "--n-epochs", "1",
        "--minibatch-size", "64", "--checkpoint-every", "1", "--quiet", "--tensorboard", "false"]
SETTINGS = dict(deadline=None, derandomize=True, suppress_health_check=list(HealthCheck), database=None)
TALLY: Counter = Counter()

# ---------------------------------------------------------------- values

SPECIAL_TEXT = ["nan", "NaN", "inf", "-inf", "Infinity", "-1", "0", "-0.0", "1e309", "1e-320", "1.5", "", " ", "x",
                "true", "none", "[1]", "{}", "null", "1_000", "0x10", "-9" * 30]
text_values = st.one_of(
    st.sampled_from(SPECIAL_TEXT),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-10**20, 4).map(str),  # positive ints stay small: a big budget is valid, merely slow
    st.text(max_size=6),
)
json_scalars = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, -1, 0, -0.0, 1e308, -1e308, 1e-320, 0.5, True, False, None,
                     "", "x", "softmax", "world"]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-10**6, 200),  # no huge ints: a 10**9-unit network is valid, merely out of memory
    st.text(max_size=4),
)
json_values = st.one_of(json_scalars, st.lists(json_scalars, max_size=4), st.dictionaries(st.text(max_size=3),
                                                                                         json_scalars, max_size=2))


def _json(d: dict) -> str:
    return json.dumps(d)  # NaN and Infinity as Python's json writes (and reads) them


# ---------------------------------------------------------------- the oracle


def run_and_check(argv: list[str], root: Path) -> int:
    """Run ``hatrl train ARGV --out NEW`` in process; assert the outcome is a run, or one line and no directory."""
    out = Path(tempfile.mkdtemp(dir=root)) / "run"
    err, stdout = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(stdout):
        try:
            code = main(["train", *argv, "--out", str(out)])
        finally:
            torch.set_num_threads(1)
    text = err.getvalue()
    TALLY[code] += 1
    if code == 0:
        assert (out / CHECKPOINT).exists(), text
        return code
    assert code in (2, 3), (argv, code, text)
    assert text.count("\n") == 1 and text.startswith("hatrl: error: "), (argv, text)
    assert not out.exists(), (argv, text, sorted(p.name for p in out.iterdir()))
    return code


FIELDS = [(f.name, f.type) for cls in (TrainConfig, PPOConfig) for f in dataclasses.fields(cls)
          if f.name not in ("ppo", "init_from")]
DICT_FIELDS = {"env_kwargs", "policy_kwargs", "method_kwargs"}
KEYS = {"policy_kwargs": ["hidden", "activation", "log_std_init", "preset", "n_primitives", "primitive_trunk",
                          "log_std_min", "log_std_max", "mean_init_gain", "critic_hidden"],
        "method_kwargs": ["alpha", "beta", "kl_max", "ur_mode", "period"],
        "env_kwargs": ["ctrl_cost_weight", "reset_noise_scale", "healthy_reward", "frame_skip"]}


@st.composite
def field_values(draw) -> list[str]:
    """One or two fields of the tiny base config set to hostile values (JSON fields: hostile objects)."""
    argv = []
    for name, _ in draw(st.lists(st.sampled_from(FIELDS), min_size=1, max_size=2, unique=True)):
        if name in DICT_FIELDS:
            keys = KEYS[name] + ["bogus"]
            value = _json(draw(st.dictionaries(st.sampled_from(keys), json_values, min_size=1, max_size=2)))
            if draw(st.booleans()) and name == "method_kwargs":
                argv += ["--method", draw(st.sampled_from(["hat", "mcp", "mlsh", "option-critic"]))]
        else:
            value = draw(text_values)
        argv += [_flag(name), value]
    return argv


def _task_kwargs() -> dict[str, list[str]]:
    out = {}
    for task in TASKS.values():
        params = inspect.signature(task_class(task).__init__).parameters
        out[task.id] = [n for n, p in params.items() if n not in ("self", "default_camera_config")
                        and p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL)]
    return out


TASK_KWARGS = _task_kwargs()


@st.composite
def task_values(draw) -> list[str]:
    """A hatrl task with one or two of its constructor keywords set to hostile values."""
    task = draw(st.sampled_from(sorted(TASK_KWARGS)))
    kwargs = draw(st.dictionaries(st.sampled_from(TASK_KWARGS[task]), json_values, min_size=1, max_size=2))
    return [*BASE, "--task", task, "--env-kwargs", _json(kwargs)]


# ---------------------------------------------------------------- the properties


@pytest.fixture(scope="module")
def root():
    with tempfile.TemporaryDirectory() as d:
        yield Path(d)
    print(f"\nhatrl train outcomes over the generated inputs (exit status: count): {dict(sorted(TALLY.items()))}")


@settings(max_examples=150, **SETTINGS)
@given(argv=field_values())
@example(argv=["--seed", "-1"])  # found by this test: numpy's seed range, a traceback after the envs were built
@example(argv=["--policy-kwargs", '{"activation": NaN}'])  # found by this test: only TypeErrors were caught
@example(argv=["--policy-kwargs", '{"hidden": [-1]}'])  # torch's "negative dimension" RuntimeError
@example(argv=["--vf-coef", "nan"])  # passed the range checks, diverged in the first update, left a directory
@example(argv=["--method", "hat", "--method-kwargs", '{"alpha": Infinity}'])
def test_any_value_of_any_config_field_is_a_run_or_one_line(root, argv):
    run_and_check([*BASE, *argv], root)


@settings(max_examples=60, **SETTINGS)
@given(argv=task_values())
@example(argv=[*BASE, "--task", "hatrl/AntContinuousGoal-v0", "--env-kwargs", '{"goal_arc": [1]}'])
@example(argv=[*BASE, "--task", "hatrl/WalkerTerrain-v0", "--env-kwargs", '{"slope_range_deg": [20, 10]}'])
@example(argv=[*BASE, "--task", "HalfCheetah-v5", "--env-kwargs", '{"ctrl_cost_weight": "x"}'])
def test_any_value_of_any_task_keyword_is_a_run_or_one_line(root, argv):
    run_and_check(argv, root)
