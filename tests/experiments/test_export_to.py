"""``hatrl experiment --export-to DEST``: the results directory is exported (``hatrl export``) each time a job
finishes and after the report, so that a lost machine costs no finished job; a destination inside ``--out`` is
refused before anything runs."""

from __future__ import annotations

import pytest
from toy import TOY_SCALE, toy_experiment

from hatrl.cli import main
from hatrl.errors import ConfigError
from hatrl.experiments.suite import run_experiments

PRE = "runs/pretrain/Counter/gaussian/256/seed{seed}"


def test_every_finished_job_is_exported_as_it_finishes_and_the_report_after(tmp_path, capsys):
    out, dest = tmp_path / "runs", tmp_path / "results"
    res = run_experiments([toy_experiment()], TOY_SCALE, out, workers=2, quiet=True, export_to=dest)
    assert res is not None and res.ok
    err = capsys.readouterr().err
    assert err.count(f"to {dest} after ") == len(res.done)  # one export per finished job (said, though quiet)
    assert f"to {dest}" in err.splitlines()[-1]  # and a last one after the report
    for jid in res.done:
        assert (dest / jid).is_dir(), jid
    assert (dest / "report.md").read_text() == (out / "report.md").read_text()
    assert not list(dest.rglob("checkpoint.pt")) and list(out.rglob("checkpoint.pt"))
    (dest / "NOTES.md").write_text("mine")
    res = run_experiments([toy_experiment()], TOY_SCALE, out, workers=2, quiet=True, export_to=dest)
    assert res is not None and res.ok and sorted(res.skipped) == sorted(res.done)
    err = capsys.readouterr().err
    assert err.count(" after ") == 1  # the finished jobs at the start: one export, not one each
    assert (dest / "NOTES.md").read_text() == "mine"  # what only the destination holds stays


@pytest.mark.parametrize("where", ["runs", "runs/results"])
def test_a_destination_in_the_results_directory_is_refused_before_anything_runs(tmp_path, where):
    with pytest.raises(ConfigError, match="must lie outside the results directory"):
        run_experiments([toy_experiment()], TOY_SCALE, tmp_path / "runs", quiet=True, export_to=tmp_path / where)
    assert not (tmp_path / "runs").exists()


def test_the_cli_refuses_a_file_as_the_destination(tmp_path, capsys):
    f = tmp_path / "results.txt"
    f.write_text("x")
    code = main(["experiment", "comparison", "--scale", "tiny", "--out", str(tmp_path / "runs"), "--export-to", str(f)])
    assert code == 2 and "is a file; give a directory" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists() and f.read_text() == "x"


def test_a_destination_of_another_scale_is_refused_before_anything_runs(tmp_path):
    """Two versions of a scale have the same job ids: one's export would overwrite the other's runs."""
    from dataclasses import replace

    dest = tmp_path / "results"
    assert run_experiments([toy_experiment()], replace(TOY_SCALE, seeds=1), tmp_path / "a", quiet=True,
                           export_to=dest).ok
    before = sorted(p.relative_to(dest).as_posix() for p in dest.rglob("*"))
    other = replace(TOY_SCALE, seeds=1, name="toy-v2")
    with pytest.raises(ConfigError, match=r"holds results of scale toy and .* of toy-v2: give each scale"):
        run_experiments([toy_experiment()], other, tmp_path / "b", quiet=True, export_to=dest)
    assert not (tmp_path / "b").exists() and sorted(p.relative_to(dest).as_posix() for p in dest.rglob("*")) == before
