"""benchmarks/rollout_cost.py: a rollout's split sums every env's own step (several envs per policy call
included), the same 512 env steps whatever the number of envs, and a bad --n-envs is refused with what to give."""

from __future__ import annotations

import sys

import pytest

from tests.conftest import script_module


@pytest.fixture(scope="module")
def rc():
    yield from script_module("benchmarks/rollout_cost.py")


@pytest.mark.parametrize("n_envs", [1, 8])
def test_a_rollout_is_split_into_its_parts(rc, n_envs):
    (row,) = rc.measure_rollouts("flat", 1, n_envs=n_envs)
    assert set(row) == {"rollout", "task_step", "act", "vec", "normalizers", "loop"}
    assert all(v > 0 for k, v in row.items() if k != "loop")
    # the parts are disjoint timers inside the rollout's: each env's own step counted once
    assert row["task_step"] + row["act"] + row["vec"] + row["normalizers"] < row["rollout"]
    assert row["task_step"] > 0.3 * row["rollout"]  # the simulator is a large part of it, on every env


@pytest.mark.parametrize("bad", ["3", "0", "1,x", ""])
def test_a_bad_n_envs_is_refused(rc, monkeypatch, capsys, bad):
    monkeypatch.setattr(sys, "argv", ["rollout_cost.py", "--n-envs", bad, "--no-write"])
    with pytest.raises(SystemExit) as e:
        rc.main()
    assert e.value.code == 2 and "divisors of 512" in capsys.readouterr().err
