"""benchmarks/candidate_cost.py: it measures the cost study's candidates from the configs their study runs train
with, each against its own phase's base, refuses what it cannot measure, and writes its page keeping the findings."""

from __future__ import annotations

import re

import pytest

from tests.conftest import script_module


@pytest.fixture(scope="module")
def cc():
    yield from script_module("benchmarks/candidate_cost.py")


def test_every_phase_starts_with_its_base_and_only_keeps_it(cc):
    every = cc.candidates(list(cc.cs.PHASES), None)
    assert len(every) == len(cc.cs.CANDIDATES)
    picked = cc.candidates(["flat", "hat-pretrain"], ["mb64", "k4"])
    assert [(c.phase, c.name) for c in picked] == [
        ("flat", "base"), ("flat", "mb64"), ("hat-pretrain", "base"), ("hat-pretrain", "mb64"), ("hat-pretrain", "k4")]


def test_each_ratio_is_against_its_own_phases_base_in_the_same_round(cc):
    res = {"flat/base": [[100.0, 100.0], [200.0, 200.0]], "flat/mb64": [[100.0, 50.0], [150.0, 50.0]],
           "hat-transfer/base": [[300.0, 100.0], [300.0, 100.0]], "hat-transfer/mb64": [[100.0, 100.0], [300.0, 100.0]]}
    out = cc.summarize(res)
    assert out["flat/base"]["ratio"] == [1.0, 1.0]
    assert out["flat/mb64"]["total"] == [150.0, 200.0]
    assert out["flat/mb64"]["ratio"] == [0.75, 0.5]
    assert out["hat-transfer/mb64"]["ratio"] == [0.5, 1.0]


@pytest.mark.parametrize("argv, match", [
    (["--phases", "flat,walker"], r"--phases 'flat,walker': unknown \['walker'\]"),
    (["--phases", ","], r"none given"),
    (["--only", "mb65"], r"unknown candidate\(s\) mb65 of the phases .*cost_study.py --list"),
    (["--phases", "flat", "--only", "k4"], r"unknown candidate\(s\) k4 of the phases flat;"),
    (["--rounds", "0"], r"--rounds must be >= 1"),
])
def test_bad_arguments_fail_with_what_to_change(cc, capsys, argv, match):
    with pytest.raises(SystemExit) as e:
        cc.main(argv)
    assert e.value.code == 2
    assert re.search(match, capsys.readouterr().err)


def test_a_measurement_from_the_study_runs_configs(cc, tmp_path, monkeypatch):
    page = tmp_path / "candidate_cost.md"
    page.write_text("old table\n\n## Findings\n\nwritten by hand\n")
    monkeypatch.setattr(cc, "RESULTS", page)
    cc.main(["--phases", "flat,hat-pretrain", "--only", "env4-mb64,k4", "--rounds", "1"])
    text = page.read_text()
    assert "old table" not in text and text.endswith("## Findings\n\nwritten by hand\n")
    rows = {tuple(cell.strip() for cell in line.split("|")[1:4]) for line in text.splitlines()
            if line.startswith("| flat") or line.startswith("| hat-pretrain")}
    # the pretrainings load the committed runs' parameters; k4's four primitives have other shapes
    assert rows == {("flat", "base", "trained"), ("flat", "env4-mb64", "trained"),
                    ("hat-pretrain", "base", "trained"), ("hat-pretrain", "env4-mb64", "trained"),
                    ("hat-pretrain", "k4", "initial")}
    assert "| flat | base | trained |" in text and "**1.00x** | 1.00-1.00 |" in text


def test_a_candidate_of_other_shapes_starts_wholly_from_its_initialization(cc):
    import torch

    from hatrl.train import build

    c = cc.cs.CANDIDATES["hat-pretrain", "k4"]
    engine, envs, start = cc.make_engine(c, 200)
    try:
        ref, ref_envs = build(cc.cs.resolved(c, 200), full_info=False)
        ref.reset(200)
        ref_envs.close()
        assert start == "initial"
        for (k, a), b in zip(engine.policy.state_dict().items(), ref.policy.state_dict().values(), strict=True):
            assert torch.equal(a, b), k  # not one trained tensor copied in
        assert engine.obs_norm.state_dict()["state"]["count"] == ref.obs_norm.state_dict()["state"]["count"]
    finally:
        envs.close()


def test_the_engine_is_the_study_runs_own(cc):
    c = cc.cs.CANDIDATES["hat-transfer", "env8-mb64"]
    engine, envs, start = cc.make_engine(c, 200)
    try:
        cfg = cc.cs.resolved(c, 200)
        assert start == "source" and engine.n_envs == 8 == cfg.n_envs
        assert engine.p == cfg.ppo
    finally:
        envs.close()
