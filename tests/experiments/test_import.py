"""Import jobs: an experiment that starts from finished (packed) pretrainings instead of training them."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import pytest
from toy import TOY_SCALE, toy_experiment

from hatrl.analysis.curves import read_progress
from hatrl.errors import ConfigError, RunDirError
from hatrl.experiments.jobs import plan
from hatrl.experiments.suite import run_experiments
from hatrl.pack import pack_run

PRE = "runs/pretrain/Counter/gaussian/256/seed0"


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """The toy experiment trained in full, and its seed-0 pretraining packed."""
    out = tmp_path_factory.mktemp("trained") / "res"
    res = run_experiments([toy_experiment()], TOY_SCALE, out, workers=2, quiet=True, report=False)
    assert res is not None and res.ok
    packed = out.parent / "packed"
    pack_run(out / PRE, packed)
    return out, packed


def _transfers(graph, seed):
    return sorted(j for j, job in graph.jobs.items() if j.startswith("runs/transfer/") and job.seed == seed)


def test_a_sweep_starts_from_the_imported_pretraining_and_trains_the_same_transfers(trained, tmp_path):
    full, packed = trained
    scale = replace(TOY_SCALE, pretrained={"Counter/gaussian": str(packed)}, pretrain_seed=0)
    graph, _ = plan([toy_experiment()], scale)
    pre = [j for j in graph.jobs.values() if j.id.startswith("runs/pretrain/")]
    assert [(j.id, j.kind, j.source, j.steps) for j in pre] == [(PRE, "import", str(packed), 0)]
    for seed in (0, 1):  # every seed's transfers start from the one pretraining of seed 0
        assert all(graph.jobs[t].init_from == PRE for t in _transfers(graph, seed))
    out = tmp_path / "res"
    res = run_experiments([toy_experiment()], scale, out, workers=2, quiet=True, report=False)
    assert res is not None and res.ok and not res.skipped
    assert (out / PRE / "checkpoint.pt").read_bytes() == (packed / "checkpoint.pt").read_bytes()
    # seed 0 started from the same pretraining as the full sweep's seed 0, so it is the same run
    for t in _transfers(graph, 0):
        assert (read_progress(out / t)["policy_loss"] == read_progress(full / t)["policy_loss"]).all()
    # seed 1 started from seed 0's pretraining, not from a pretraining of its own: another run, under another id
    t1 = _transfers(graph, 1)[0]
    own = t1.replace(".seed0/seed1", "/seed1")
    assert t1 != own and not (out / own).exists() and (full / own).exists()
    assert not (read_progress(out / t1)["policy_loss"] == read_progress(full / own)["policy_loss"]).all()
    assert json.loads((out / PRE / "IMPORTED.json").read_text()) == {"source": str(packed.resolve())}
    assert not (out / PRE.replace("seed0", "seed1")).exists()
    # the report counts the one pretraining once, not once per seed
    from hatrl.analysis.results import load_results

    ft = [s for s in load_results(out)[0].series if s.method == "finetune"]
    assert ft and all(len(s.pretrain) == 1 and s.pretrainings_planned == 1 and s.planned == 2 for s in ft)
    # a rerun skips everything, the import included
    res = run_experiments([toy_experiment()], scale, out, workers=2, quiet=True, report=False)
    assert res is not None and res.ok and sorted(res.skipped) == sorted(graph.jobs)


def test_an_import_of_another_config_or_of_a_missing_run_is_refused_before_anything_runs(trained, tmp_path):
    from hatrl.experiments.work import _import

    full, _ = trained
    other = tmp_path / "other"
    pack_run(full / "runs/scratch/Counter/gaussian/192/seed0", other)  # another task budget and seed layout
    for source, message in ((other, "was trained with other settings than this experiment's pretraining"),
                            (tmp_path / "missing", "is missing")):
        scale = replace(TOY_SCALE, seeds=1, pretrained={"Counter/gaussian": str(source)})
        out = tmp_path / f"res-{source.name}"
        with pytest.raises(RunDirError, match=message):
            run_experiments([toy_experiment()], scale, out, workers=1, quiet=True, report=False)
        assert not out.exists()
        # and the job itself checks again when it runs (a source changed after the sweep started)
        graph, _ = plan([toy_experiment()], scale)
        with pytest.raises(RunDirError, match=message):
            _import(graph.jobs[PRE], out)
        assert not (out / PRE).exists()


def test_a_scale_names_its_pretrained_runs_by_source_and_method():
    with pytest.raises(ConfigError, match="<source task>/<hatrl method>"):
        replace(TOY_SCALE, pretrained={"gaussian": "x"})
    with pytest.raises(ConfigError, match="pretrain_seed"):
        replace(TOY_SCALE, pretrain_seed=-1)


def test_a_long_job_id_gets_a_file_name_a_file_system_takes_and_distinct_ids_distinct_names():
    from hatrl.experiments.work import SAFE_NAME_MAX, safe_name

    short = "runs/pretrain/Counter/gaussian/256/seed0"
    assert safe_name(short) == short.replace("/", "__")
    long_a, long_b = ("rollouts/evaluate/" + "x" * 300 + "/seed0", "rollouts/evaluate/" + "x" * 300 + "/seed1")
    assert len(safe_name(long_a)) == SAFE_NAME_MAX and safe_name(long_a) != safe_name(long_b)
    assert safe_name(long_a) == safe_name(long_a)


def test_a_run_given_with_pretrained_stands_for_the_pretraining_of_its_own_seed_only(trained, tmp_path):
    from hatrl.experiments.suite import with_pretrained

    full, packed = trained
    scale, added = with_pretrained(TOY_SCALE, [packed])
    assert added == {str(packed.resolve()): "Counter/gaussian/seed0"}
    graph, _ = plan([toy_experiment()], scale)
    kinds = {j.seed: j.kind for j in graph.jobs.values() if j.id.startswith("runs/pretrain/")}
    assert kinds == {0: "import", 1: "train"}  # seed 1 trains its own: the committed run is seed 0's
    out = tmp_path / "res"
    res = run_experiments([toy_experiment()], TOY_SCALE, out, workers=2, quiet=True, report=False,
                          pretrained=[packed])
    assert res is not None and res.ok
    assert (out / PRE / "checkpoint.pt").read_bytes() == (packed / "checkpoint.pt").read_bytes()
    pre1 = PRE.replace("seed0", "seed1")
    assert (read_progress(out / pre1)["policy_loss"] == read_progress(full / pre1)["policy_loss"]).all()


def test_a_bad_pretrained_run_fails_before_anything_runs(trained, tmp_path):
    full, packed = trained
    seed1 = tmp_path / "seed1"
    pack_run(full / PRE.replace("seed0", "seed1"), seed1)
    transfer = next(p.parent for p in (full / "runs/transfer").rglob("config.json"))
    scratch = full / "runs/scratch/Counter/gaussian/192/seed0"  # Counter/gaussian/seed0 too, another budget
    cases = ((tmp_path / "nothing", ConfigError, "not a run directory"),
             (transfer, ConfigError, "is a transfer"),
             (scratch, RunDirError, "other settings than this experiment's pretraining"))
    for i, (run, err, message) in enumerate(cases):
        out = tmp_path / f"res{i}"
        with pytest.raises(err, match=message):
            run_experiments([toy_experiment()], TOY_SCALE, out, workers=1, quiet=True, report=False,
                            pretrained=[run])
        assert not out.exists()
    with pytest.raises(ConfigError, match="are both the pretraining Counter/gaussian/seed0"):
        run_experiments([toy_experiment()], TOY_SCALE, tmp_path / "r", quiet=True, pretrained=[packed, full / PRE])
    one_seed = replace(TOY_SCALE, seeds=1)
    with pytest.raises(ConfigError, match=r"Counter/gaussian/seed1, which no pretraining of this plan can stand "
                                          r"for \(those it can: Counter/gaussian/seed0;"):
        run_experiments([toy_experiment()], one_seed, tmp_path / "r", quiet=True, pretrained=[seed1])
    assert not (tmp_path / "r").exists()


def test_hatrl_experiment_pretrained_takes_the_committed_runs_and_refuses_a_bad_one(tmp_path, capsys):
    from hatrl.cli import main
    from hatrl.demo import PRETRAINED_DIR

    runs = ",".join(str(PRETRAINED_DIR / "ant" / m) for m in ("hat", "mcp", "flat"))
    argv = ["experiment", "comparison", "--scale", "standard-v1", "--seeds", "1", "--tasks", "TransAntContinuousGoal",
            "--out", str(tmp_path / "res"), "--dry-run"]
    assert main([*argv, "--pretrained", runs]) == 0
    printed = capsys.readouterr().out
    assert "import         3 jobs" in printed and "pretrain       2 jobs" in printed  # Option-Critic's, MLSH's
    assert main([*argv, "--pretrained", str(tmp_path / "nope")]) == 2
    assert "not a run directory" in capsys.readouterr().err
    # the quick scale's pretrainings are other settings: refused up front
    assert main([*argv[:3], "quick", *argv[4:], "--pretrained", runs]) == 2
    assert "other settings" in capsys.readouterr().err


def test_what_a_results_directory_already_holds_at_an_import_or_a_pretraining_is_never_taken_silently(trained,
                                                                                                        tmp_path):
    full, packed = trained
    other = tmp_path / "other"
    pack_run(full / PRE, other)  # the same run, packed elsewhere: another source
    out = tmp_path / "res"
    one = replace(TOY_SCALE, seeds=1)
    res = run_experiments([toy_experiment()], one, out, workers=2, quiet=True, report=False, pretrained=[packed])
    assert res is not None and res.ok
    # the same command again: skipped, nothing refused
    res = run_experiments([toy_experiment()], one, out, workers=2, quiet=True, report=False, pretrained=[packed])
    assert res is not None and res.ok and sorted(res.skipped) == sorted(res.done)
    with pytest.raises(ConfigError, match=f"holds an import of {packed.resolve()}, not the pretrained run"):
        run_experiments([toy_experiment()], one, out, quiet=True, pretrained=[other])
    with pytest.raises(ConfigError, match="holds a run imported from .* where this plan trains one"):
        run_experiments([toy_experiment()], one, out, quiet=True)  # e.g. `hatrl demo --full` after `hatrl demo`
    trained_here = tmp_path / "trained-here"
    run_experiments([toy_experiment()], one, trained_here, workers=2, quiet=True, report=False)
    with pytest.raises(ConfigError, match="holds a run trained there, not the pretrained run"):
        run_experiments([toy_experiment()], one, trained_here, quiet=True, pretrained=[packed])


def test_a_sweep_into_its_own_export_copies_the_exported_import_in_again(trained, tmp_path):
    """``hatrl export`` leaves the imported pretraining's checkpoint out; a later sweep into the export (the next
    seeds, as the standard scale goes on session after session) copies that pretraining in again from its source
    and trains the new seeds from it, where it was refused as "an import of X, not the pretrained run X"."""
    from hatrl.experiments.suite import export_results

    _, packed = trained
    scale = replace(TOY_SCALE, pretrained={"Counter/gaussian": str(packed)}, pretrain_seed=0)
    out, dest = tmp_path / "sweep", tmp_path / "export"
    res = run_experiments([toy_experiment()], scale, out, workers=2, quiet=True, report=False, only_seeds=[0])
    assert res is not None and res.ok
    export_results(out, dest)
    assert not (dest / PRE / "checkpoint.pt").exists()
    res = run_experiments([toy_experiment()], scale, dest, workers=2, quiet=True, report=False, only_seeds=[1])
    assert res is not None and res.ok and PRE in res.done
    assert (dest / PRE / "checkpoint.pt").read_bytes() == (packed / "checkpoint.pt").read_bytes()
    graph, _ = plan([toy_experiment()], scale)
    assert all((dest / t / "checkpoint.pt").exists() for t in _transfers(graph, 1))  # trained from it
    assert not any((dest / t / "checkpoint.pt").exists() for t in _transfers(graph, 0))  # the export's, kept
    assert not list(dest.rglob("*.exported")) and not list(dest.rglob("*.importing"))
    # a pretraining trained in the sweep, packed (as pretrained/ holds them) and exported: the same, it is the
    # pack's source (PACKED.json names this job's place) with this job's config
    full, packed = trained
    dest2 = tmp_path / "export2"
    export_results(full, dest2)
    shutil.rmtree(dest2 / "runs/scratch")  # Scratch's seed 1 is finished there (the toy plans it whatever --methods)
    res = run_experiments([toy_experiment()], scale, dest2, workers=2, quiet=True, report=False, only_seeds=[1])
    assert res is not None and res.ok and PRE in res.done
    assert json.loads((dest2 / PRE / "IMPORTED.json").read_text()) == {"source": str(packed.resolve())}
    other = tmp_path / "other"  # the same run packed from another place is another source: still refused there
    shutil.copytree(full / PRE, tmp_path / "elsewhere" / "seed0")
    pack_run(tmp_path / "elsewhere" / "seed0", other)
    dest3 = tmp_path / "export3"
    export_results(full, dest3)
    shutil.rmtree(dest3 / "runs/scratch")
    with pytest.raises(ConfigError, match="holds an unfinished or other run, not the pretrained run"):
        run_experiments([toy_experiment()], replace(scale, pretrained={"Counter/gaussian/seed0": str(other)}),
                        dest3, quiet=True, only_seeds=[1])


def test_a_pretrained_key_that_stands_for_no_pretraining_of_the_plan_is_refused(trained, tmp_path):
    _, packed = trained
    scale = replace(TOY_SCALE, pretrained={"Counter/mlsh": str(packed)}, pretrain_seed=0)
    with pytest.raises(ConfigError, match="the pretrained run key 'Counter/mlsh', which no pretraining of this plan "
                                          "can stand for .*Counter/gaussian/seed0"):
        run_experiments([toy_experiment()], scale, tmp_path / "res", quiet=True)
    assert not (tmp_path / "res").exists()


def test_a_committed_pretraining_of_another_version_names_the_scale_that_imports_it(tmp_path, capsys):
    """The committed pretrainings are standard-v1's: at standard-v2 the refusal says which scale takes them."""
    from hatrl.cli import main

    src = Path(__file__).resolve().parents[2] / "pretrained" / "ant" / "hat"
    code = main(["experiment", "comparison", "--scale", "standard-v2", "--tasks", "TransAntContinuousGoal",
                 "--methods", "hat", "--seeds", "1", "--pretrained", str(src), "--dry-run"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert "it was trained at standard-v1's settings: `--scale standard-v1` imports it" in err
