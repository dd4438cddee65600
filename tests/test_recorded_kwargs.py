"""A run records every resolved method kwarg, so a later change of a default does not change it: resumed, extended
or evaluated, it keeps what it was made with; a run made before the record keeps the defaults of its time."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
import torch
from conftest import tiny_config

from hatrl.algos.regularizers import DEFAULT_KL_MAX
from hatrl.errors import RunDirError
from hatrl.methods import get_method
from hatrl.methods.hat import HAT_LEGACY_KWARGS, HAT_PRETRAIN_KWARGS
from hatrl.runs import CHECKPOINT, read_config
from hatrl.train import train

TASK = "hatrl/AntContinuousGoal-v0"
# a small composite that trains in a fraction of a second per update; DR and UR on (they read kl_max), its
# primitives apart from the start (large initial means, small stds) so that DR's bound matters
POLICY = {"n_primitives": 3, "primitive_trunk": [16], "primitive_branch": [16], "gating_state_hidden": [16],
          "gating_goal_hidden": [8], "gating_hidden": [16], "critic_hidden": [16], "mean_init_gain": 3.0,
          "log_std_init": -2.5}


def _cfg(**kw):
    return tiny_config(TASK, method="hat", policy_kwargs=POLICY,
                       **{"total_steps": 64 * 2, "method_kwargs": {"alpha": 0.5, "beta": 0.1}, **kw})


def _saved(run):
    return json.loads((run / "config.json").read_text())["config"]["method_kwargs"]


def _params(run):
    return torch.load(run / CHECKPOINT, weights_only=False)["engine"]["policy"]


def test_the_default_bound_changed_and_old_runs_keep_theirs():
    assert DEFAULT_KL_MAX == 10.0 and HAT_PRETRAIN_KWARGS["kl_max"] == DEFAULT_KL_MAX
    assert HAT_LEGACY_KWARGS == {"kl_max": 2.0}
    hat = get_method("hat")
    assert hat.recorded_kwargs({"alpha": 0.5})["kl_max"] == 2.0  # recorded before: the default of its time
    assert hat.recorded_kwargs({"alpha": 0.5, "kl_max": 7.0})["kl_max"] == 7.0  # given: as given
    full = hat.resolve_kwargs({"alpha": 0.5})
    assert hat.recorded_kwargs(full) == full  # recorded since: exactly the record


def test_a_new_run_records_every_resolved_kwarg(tmp_path):
    run = train(_cfg(), tmp_path / "r", progress=False)
    assert _saved(run) == {**HAT_PRETRAIN_KWARGS, "alpha": 0.5, "beta": 0.1}
    assert read_config(run).method_kwargs == _saved(run)
    # resumed with only the kwargs given, or none: no difference; a kwarg given differently: refused, untouched
    before = (run / "config.json").read_text()
    train(_cfg(total_steps=64 * 3), run, resume=True, progress=False)
    with pytest.raises(RunDirError, match="kl_max"):
        train(_cfg(total_steps=64 * 4, method_kwargs={"alpha": 0.5, "beta": 0.1, "kl_max": 3.0}), run,
              resume=True, progress=False)
    assert json.loads((run / "config.json").read_text())["config"]["total_steps"] == 64 * 3
    assert json.loads(before)["config"]["method_kwargs"] == _saved(run)


def test_a_run_made_before_the_record_resumes_with_the_defaults_of_its_time(tmp_path):
    """Two runs made with DR's bound at 2: one says so in its record, the other is a copy whose config.json holds
    only the kwargs given (as runs made before the record did). Extended alike, they stay bit-identical: the old run
    kept bound 2, not today's default 10; a third run extended under bound 10 differs (the bound matters here)."""
    given = {"alpha": 0.5, "beta": 0.1}
    old = train(_cfg(method_kwargs={**given, "kl_max": 2.0}), tmp_path / "explicit", progress=False)
    legacy = tmp_path / "legacy"
    legacy.mkdir()
    for f in old.iterdir():
        (legacy / f.name).write_bytes(f.read_bytes())
    meta = json.loads((legacy / "config.json").read_text())
    meta["config"]["method_kwargs"] = dict(given)
    (legacy / "config.json").write_text(json.dumps(meta))
    assert read_config(legacy).method_kwargs["kl_max"] == 2.0
    ten = tmp_path / "ten"
    ten.mkdir()
    for f in old.iterdir():
        (ten / f.name).write_bytes(f.read_bytes())
    meta["config"]["method_kwargs"] = {**HAT_PRETRAIN_KWARGS, **given}
    (ten / "config.json").write_text(json.dumps(meta))
    for run in (old, legacy, ten):
        train(_cfg(total_steps=64 * 6), run, resume=True, progress=False)
    a, b, c = _params(old), _params(legacy), _params(ten)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert any(not torch.equal(a[k], c[k]) for k in a)
    assert _saved(legacy) == given  # the record of an old run is not rewritten


def test_an_evaluation_of_an_old_run_reads_the_defaults_of_its_time(tmp_path):
    run = train(_cfg(), tmp_path / "r", progress=False)
    meta = json.loads((run / "config.json").read_text())
    meta["config"]["method_kwargs"] = {}
    (run / "config.json").write_text(json.dumps(meta))
    cfg = read_config(run)
    assert cfg.method_kwargs == {**HAT_PRETRAIN_KWARGS, **HAT_LEGACY_KWARGS}
    assert replace(cfg, method_kwargs={}).method_kwargs == {}  # read_config fills, the dataclass does not
