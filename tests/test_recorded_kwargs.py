"""A run records every resolved method kwarg, so a later change of a default does not change it: resumed, extended
or evaluated, it keeps what it was made with. A kwarg a run's config does not record reads as today's default; a
run made before the record, when DR's bound defaulted to 2, keeps its bound once tools/restamp_removed_options.py
has written it in (and only then: that is why the tool is run over every tree of runs)."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import pytest
import torch
from conftest import tiny_config

from hatrl.algos.regularizers import DEFAULT_KL_MAX
from hatrl.errors import RunDirError
from hatrl.methods import get_method
from hatrl.methods.hat import HAT_PRETRAIN_KWARGS, HAT_TRANSFER_KWARGS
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


def _copy(run, dest, method_kwargs):
    """A copy of ``run`` whose config.json records ``method_kwargs`` (in hatrl's layout)."""
    shutil.copytree(run, dest)
    meta = json.loads((dest / "config.json").read_text())
    meta["config"]["method_kwargs"] = method_kwargs
    (dest / "config.json").write_text(json.dumps(meta, indent=2, sort_keys=True))
    return dest


def test_a_kwarg_a_config_does_not_record_reads_as_todays_default():
    assert DEFAULT_KL_MAX == 10.0 and HAT_PRETRAIN_KWARGS["kl_max"] == DEFAULT_KL_MAX
    hat = get_method("hat")
    assert hat.resolve_kwargs({"alpha": 0.5}) == {**HAT_PRETRAIN_KWARGS, "alpha": 0.5}
    assert hat.resolve_kwargs({"alpha": 0.5, "kl_max": 7.0})["kl_max"] == 7.0  # recorded: as recorded
    full = hat.resolve_kwargs({"alpha": 0.5})
    assert hat.resolve_kwargs(full) == full
    # a transfer recorded before period_unit existed: the unit every run had before it
    assert hat.resolve_kwargs({"period": 5}, transfer=True) == {**HAT_TRANSFER_KWARGS, "period_unit": "update"}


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


def test_a_run_made_before_the_record_resumes_as_it_was_made_once_restamped(tmp_path, restamp_tool):
    """Three copies of a run made with DR's bound at 2: one says so in its record; one holds only the kwargs given,
    as runs made before the record did, and is re-stamped; one likewise, not re-stamped. Extended alike, the first
    two stay bit-identical (the re-stamped run kept bound 2); the third reads today's default 10 and differs (the
    bound matters here)."""
    given = {"alpha": 0.5, "beta": 0.1}
    explicit = train(_cfg(method_kwargs={**given, "kl_max": 2.0}), tmp_path / "explicit", progress=False)
    restamped = _copy(explicit, tmp_path / "restamped", dict(given))
    unstamped = _copy(explicit, tmp_path / "unstamped", dict(given))
    assert restamp_tool.main([str(restamped)]) == 0
    assert _saved(restamped) == {**given, "kl_max": 2.0} and read_config(restamped) == read_config(explicit)
    assert read_config(unstamped).method_kwargs["kl_max"] == DEFAULT_KL_MAX
    for run in (explicit, restamped, unstamped):
        train(_cfg(total_steps=64 * 6), run, resume=True, progress=False)
    a, b, c = _params(explicit), _params(restamped), _params(unstamped)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert any(not torch.equal(a[k], c[k]) for k in a)


def test_an_evaluation_reads_the_kwargs_a_config_does_not_record_at_todays_defaults(tmp_path):
    run = _copy(train(_cfg(), tmp_path / "r", progress=False), tmp_path / "none", {})
    cfg = read_config(run)
    assert cfg.method_kwargs == HAT_PRETRAIN_KWARGS
    assert replace(cfg, method_kwargs={}).method_kwargs == {}  # read_config fills, the dataclass does not
