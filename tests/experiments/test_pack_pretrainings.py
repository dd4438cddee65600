"""``hatrl experiment --pack-pretrainings TEMPLATE``: every pretraining a sweep trains is packed the moment it
finishes (and those finished before, when the sweep starts), never over an existing destination."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest
from toy import TOY_SCALE, toy_experiment

from hatrl.cli import main
from hatrl.errors import ConfigError
from hatrl.experiments.scales import STANDARD
from hatrl.experiments.suite import run_experiments

PRE = "runs/pretrain/Counter/gaussian/256/seed{seed}"


def test_each_pretraining_is_packed_as_it_finishes_and_a_rerun_keeps_the_packs(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    out, packs = tmp_path / "res", tmp_path / "packed"
    template = str(packs / "{task}" / "{method}" / "seed{seed}")
    res = run_experiments([toy_experiment()], TOY_SCALE, out, workers=2, quiet=True, report=False,
                          pack_pretrainings=template)
    assert res is not None and res.ok
    assert capsys.readouterr().err.count("packed  runs/pretrain/") == TOY_SCALE.seeds  # said, though quiet
    for seed in range(TOY_SCALE.seeds):
        info = json.loads((packs / "Counter" / "gaussian" / f"seed{seed}" / "PACKED.json").read_text())
        assert info["finished"] and info["seed"] == seed
        assert Path(info["source"]).resolve() == (out / PRE.format(seed=seed)).resolve()  # (relative under cwd)
    stamp = (packs / "Counter" / "gaussian" / "seed0" / "PACKED.json").read_text()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # the packs' sources recorded relative to where they were made: still theirs
    res = run_experiments([toy_experiment()], TOY_SCALE, out, workers=2, quiet=True, report=False,
                          pack_pretrainings=template)  # everything finished: the packs are taken as done
    assert res is not None and res.ok and sorted(res.skipped) == sorted(res.done)
    assert (packs / "Counter" / "gaussian" / "seed0" / "PACKED.json").read_text() == stamp
    err = capsys.readouterr().err
    assert "not packed" not in err and "packed  " not in err  # (a quiet sweep says what it packs on stderr)


def test_finished_pretrainings_are_packed_at_the_start_and_a_taken_destination_is_left_as_it_is(tmp_path, capsys):
    out, packs = tmp_path / "res", tmp_path / "packed"
    one = replace(TOY_SCALE, seeds=2)
    assert run_experiments([toy_experiment()], one, out, workers=2, quiet=True, report=False).ok
    taken = packs / "gaussian" / "seed1"
    taken.mkdir(parents=True)
    (taken / "mine.txt").write_text("not a pack")
    res = run_experiments([toy_experiment()], one, out, workers=2, quiet=False, report=False,
                          pack_pretrainings=str(packs / "{method}" / "seed{seed}"))
    assert res is not None and res.ok
    assert json.loads((packs / "gaussian" / "seed0" / "PACKED.json").read_text())["finished"]
    assert sorted(p.name for p in taken.iterdir()) == ["mine.txt"]  # nothing overwritten
    assert f"not packed: {taken} exists and is no pack of {PRE.format(seed=1)}" in capsys.readouterr().err


@pytest.mark.parametrize("template, match", [
    ("packed/{method}", r"must contain \{seed\} and \{method\} or \{tag\}"),
    ("packed/{{method}}/seed{seed}", r"must contain \{seed\} and \{method\} or \{tag\}"),
    ("packed/{method}/seed{seed}/{stage}", r"KeyError 'stage'; the template takes \{task\}, \{method\}, \{tag\}, "),
    ("packed/{method}/seed{seed", r"ValueError"),
    ("packed/{task.x}/{method}/seed{seed}", r"AttributeError"),
])
def test_a_bad_template_is_refused_before_anything_runs(tmp_path, template, match):
    with pytest.raises(ConfigError, match=match):
        run_experiments([toy_experiment()], TOY_SCALE, tmp_path / "res", quiet=True, pack_pretrainings=template)
    assert not (tmp_path / "res").exists()


def test_a_template_that_would_pack_two_pretrainings_into_one_place_is_refused_naming_them(tmp_path, capsys):
    """The ablation's variants are all hatrl method hat: {method} alone does not tell them apart, {tag} does."""
    argv = ["experiment", "ablation", "--scale", "standard", "--seeds", "1", "--dry-run", "--pack-pretrainings"]
    assert main([*argv, str(tmp_path / "{task}" / "{method}" / "seed{seed}")]) == 2
    err = capsys.readouterr().err
    assert "packs two pretrainings into" in err and "runs/pretrain/" in err and "add {tag}" in err
    assert main([*argv, str(tmp_path / "{task}" / "{tag}" / "seed{seed:02d}")]) == 0  # a format spec is fine


def test_the_command_line_takes_the_template(tmp_path, capsys):
    argv = ["experiment", "comparison", "--scale", "standard", "--seeds", "1", "--tasks", "TransAntContinuousGoal",
            "--out", str(tmp_path / "res"), "--dry-run"]
    assert main([*argv, "--pack-pretrainings", str(tmp_path / "p" / "{method}" / "seed{seed}")]) == 0
    assert main([*argv, "--pack-pretrainings", str(tmp_path / "p")]) == 2
    assert "must contain {seed} and {method} or {tag}" in capsys.readouterr().err


def test_a_dry_run_needs_no_out_and_a_sweep_does(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(["experiment", "period", "--scale", "standard", "--seeds", "1", "--dry-run"]) == 0
    printed = capsys.readouterr().out
    assert f"period/{STANDARD}: 1 seeds" in printed and "already finished" not in printed  # `standard`'s version
    assert main(["experiment", "period", "--scale", "standard", "--seeds", "1"]) == 2
    err = capsys.readouterr().err
    assert "--out DIR is required" in err and "only --dry-run goes without one" in err
    assert list(tmp_path.iterdir()) == []  # nothing written anywhere


def test_another_versions_pack_of_the_same_job_id_is_left_as_it_is_and_said(tmp_path, monkeypatch, capsys):
    """Two versions of a scale have the same job ids: a pack of the job made at other settings is not taken as
    this sweep's, nor overwritten."""
    monkeypatch.chdir(tmp_path)
    template = str(tmp_path / "packed" / "seed{seed}-{method}")
    v1, v2 = replace(TOY_SCALE, seeds=1), replace(TOY_SCALE, seeds=1, ppo={**TOY_SCALE.ppo, "lr": 1e-3})
    assert run_experiments([toy_experiment()], v1, tmp_path / "v1", workers=1, quiet=True, report=False,
                           pack_pretrainings=template).ok
    stamp = (tmp_path / "packed" / "seed0-gaussian" / "PACKED.json").read_text()
    capsys.readouterr()
    assert run_experiments([toy_experiment()], v2, tmp_path / "v2", workers=1, quiet=True, report=False,
                           pack_pretrainings=template).ok
    assert "holds a pack of runs/pretrain/Counter/gaussian/256/seed0 made with other settings" in \
        capsys.readouterr().err
    assert (tmp_path / "packed" / "seed0-gaussian" / "PACKED.json").read_text() == stamp
