"""The sweep runner end to end on toy tasks: local pool, idempotent rerun, resume, SIGKILL, failures, exit status."""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import multiprocessing as mp
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from toy import SLOW_SCALE, TOY_SCALE, register_flaky, slow_experiment, toy_experiment

from hatrl.analysis.curves import read_progress
from hatrl.cli import main
from hatrl.errors import ConfigError
from hatrl.experiments import scales, specs
from hatrl.experiments.backends import LocalBackend
from hatrl.experiments.jobs import plan
from hatrl.experiments.runner import LiveView, Sweep, read_status
from hatrl.experiments.suite import run_experiments
from hatrl.experiments.work import BUSY, execute, is_finished, job_lock

HERE = Path(__file__).resolve().parent


def events(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "sweep" / "events.jsonl").read_text().splitlines()]


def updates(run: Path) -> list[int]:
    """The update column of a run's progress.csv; [] while the file has only its header (a job just started)."""
    try:
        return [int(u) for u in read_progress(run)["update"]]
    except (OSError, ValueError):
        return []


def test_local_pool_runs_a_toy_sweep_end_to_end_and_a_rerun_skips_everything(tmp_path):
    out = tmp_path / "res"
    res = run_experiments([toy_experiment(staged=True)], TOY_SCALE, out, workers=2, quiet=True)
    graph, _ = plan([toy_experiment(staged=True)], TOY_SCALE)
    assert res is not None and res.ok and sorted(res.done) == sorted(graph.jobs) and not res.skipped
    for job in graph.jobs.values():
        assert is_finished(job, out)
        assert updates(out / job.id) == list(range(1, job.config["total_steps"] // 64 + 1))
    # the staged run equals the run trained straight to the same budget, update for update
    staged = read_progress(out / "runs/pretrain/Counter/gaussian/staged/128-256/seed0")
    straight = read_progress(out / "runs/pretrain/Counter/gaussian/256/seed0")
    assert (staged["policy_loss"] == straight["policy_loss"]).all()
    assert (out / "report.md").exists() and (out / "figures" / "comparison_curves.png").exists()
    assert json.loads((out / "sweep" / "status.json").read_text())["done"] == len(graph)

    assert len(list((out / "sweep" / "done").glob("*.stamp"))) == len(graph)  # verified checkpoints
    mtimes = {j: (out / j / "progress.csv").stat().st_mtime_ns for j in graph.jobs}
    n_events = len(events(out))
    again = run_experiments([toy_experiment(staged=True)], TOY_SCALE, out, workers=2, quiet=True)
    assert again is not None and again.ok and sorted(again.skipped) == sorted(graph.jobs)
    assert len(events(out)) == n_events  # nothing started
    assert mtimes == {j: (out / j / "progress.csv").stat().st_mtime_ns for j in graph.jobs}


def test_dry_run_into_a_results_directory_says_what_is_left(tmp_path, capsys):
    """A sweep stopped after its pretrainings: the dry run marks them finished and costs only the rest."""
    out = tmp_path / "res"
    exp = toy_experiment(staged=True)
    graph, _ = plan([exp], TOY_SCALE)
    pretrain = [jid for jid in graph.jobs if "/pretrain/" in jid]
    assert 0 < len(pretrain) < len(graph)
    for jid in pretrain:  # graph order is topological: a staged pretraining after its first stage
        execute(graph.jobs[jid], out)
    capsys.readouterr()
    assert run_experiments([exp], TOY_SCALE, out, dry_run=True) is None
    text = capsys.readouterr().out
    assert f"{len(pretrain)} of {len(graph)} jobs already finished in {out}; left to run:" in text
    everything, left = text.split("left to run:")
    assert f"  {'total':10s} {len(graph):5d} jobs" in everything
    assert f"  {'total':10s} {len(graph) - len(pretrain):5d} jobs" in left
    for jid in graph.jobs:
        assert (f"  {jid}  (finished)\n" in text) == (jid in pretrain), jid
    assert run_experiments([exp], TOY_SCALE, tmp_path / "fresh", dry_run=True) is None
    assert "already finished" not in capsys.readouterr().out and not (tmp_path / "fresh").exists()


def _kill_when(proc: subprocess.Popen | mp.Process, cond, timeout: float = 60.0) -> None:
    t0 = time.time()
    while not cond():
        assert time.time() - t0 < timeout, "condition never met"
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)


def test_an_interrupted_job_resumes_from_its_checkpoint_bit_exactly(tmp_path):
    graph, _ = plan([slow_experiment()], SLOW_SCALE)
    job = graph.jobs["runs/scratch/SlowCounter/gaussian/512/seed0"]
    out = tmp_path / "res"
    p = mp.get_context("fork").Process(target=execute, args=(job, out))
    p.start()
    _kill_when(p, lambda: (out / job.id / "checkpoint.pt").exists() and len(updates(out / job.id)) >= 3)
    p.join()
    done_before = len(updates(out / job.id))
    assert 3 <= done_before < 8 and not is_finished(job, out)
    graph.jobs = {job.id: job}
    res = Sweep(graph, out, LocalBackend(out, 1)).run()
    assert res.ok and res.done == [job.id] and not res.skipped
    assert updates(out / job.id) == list(range(1, 9))  # every update once: resumed, rows replaced not doubled
    ref = tmp_path / "ref"
    assert execute(job, ref)["status"] == "done"  # the same job, never interrupted
    assert (read_progress(out / job.id)["policy_loss"] == read_progress(ref / job.id)["policy_loss"]).all()


SWEEP_SCRIPT = """
import sys
sys.path.insert(0, {here!r})
from toy import SLOW_SCALE, slow_experiment
from hatrl.experiments.suite import run_experiments
run_experiments([slow_experiment()], SLOW_SCALE, {out!r}, workers=2, quiet=True, report=False)
"""


def test_a_sweep_killed_with_sigkill_and_rerun_ends_complete_without_running_a_finished_job_twice(tmp_path):
    out = tmp_path / "res"
    code = SWEEP_SCRIPT.format(here=str(HERE), out=str(out))
    proc = subprocess.Popen([sys.executable, "-c", code], start_new_session=True)

    def some_done_some_midway() -> bool:
        try:
            ev = events(out)
        except (OSError, json.JSONDecodeError):
            return False
        done = {e["job"] for e in ev if e["event"] == "done"}
        running = {e["job"] for e in ev if e["event"] == "running"} - done
        return bool(done) and any(len(updates(out / j)) >= 2 for j in running if (out / j / "progress.csv").exists())

    def status_says_running() -> bool:  # and the live sweep is not taken for dead
        st = read_status(out)
        return some_done_some_midway() and st is not None and st["state"] == "running" and bool(st["running"])

    _kill_when(proc, status_says_running)
    proc.wait()
    t_kill = time.time()
    # workers die with the sweep (PR_SET_PDEATHSIG), and their locks with them: on a loaded machine that takes more
    # than a moment, and a lock still held means "running in another sweep" to the reader below
    from hatrl.experiments.work import is_locked

    deadline = time.time() + 60
    while time.time() < deadline and any(is_locked(out, e["job"]) for e in events(out) if e["event"] == "running"):
        time.sleep(0.1)
    finished_before = {e["job"] for e in events(out) if e["event"] == "done"}
    # the first reader sees that the sweep is gone and repairs the status and the job records (kill -9 left them
    # saying "running")
    stale = json.loads((out / "sweep" / "status.json").read_text())
    assert stale["state"] == "running" and stale["running"] and stale["pid"] == proc.pid
    st = read_status(out)
    assert st["state"] == "dead" and st["running"] == [] and f"pid {proc.pid}" in st["note"]
    assert set(st["interrupted"]) >= {r["job"] for r in stale["running"]}
    assert json.loads((out / "sweep" / "status.json").read_text()) == st
    records = [json.loads(f.read_text()) for f in (out / "sweep" / "jobs").glob("*.json")]
    assert records and not [r["id"] for r in records if r["status"] == "running"]
    graph, _ = plan([slow_experiment()], SLOW_SCALE)
    assert finished_before and len(finished_before) < len(graph)
    buf = io.StringIO()
    res = Sweep(graph, out, LocalBackend(out, 2), view=LiveView(stream=buf, plain_every=0.0), name="slow").run()
    assert res.ok and sorted(res.done) == sorted(graph.jobs)
    assert set(res.skipped) >= finished_before
    view = buf.getvalue()  # the live view: counts, measured throughput, ETA, running jobs with their progress
    assert re.search(r"slow: \d+/8 done, \d running, 0 failed, 0 blocked, \d+ pending \| \d+ steps/s \| ETA \d+m\d\ds",
                     view), view
    assert "already finished, skipped" in view and "done    runs/" in view and re.search(r"\d+%", view)
    restarted = {e["job"] for e in events(out) if e["event"] == "running" and e["time"] > t_kill}
    assert not restarted & finished_before
    for job in graph.jobs.values():  # exactly the full set of results: every update once
        assert updates(out / job.id) == list(range(1, job.config["total_steps"] // 64 + 1)), job.id
    assert read_status(out)["state"] == "finished" and read_status(out)["running"] == []


SIGINT_SCRIPT = """
import sys
sys.path.insert(0, {here!r})
from toy import SLOW_SCALE, slow_experiment
from hatrl.experiments.suite import run_experiments
res = run_experiments([slow_experiment()], SLOW_SCALE, {out!r}, workers=2, quiet=True, report=False)
sys.exit(130 if res.interrupted else 0)
"""


@pytest.mark.parametrize("how", ["ctrl-c", "sigterm"])
def test_ctrl_c_stops_the_sweep_and_its_workers_and_a_rerun_completes(tmp_path, how):
    """Ctrl-C (SIGINT to the whole foreground group) and SIGTERM to the sweep's process alone (``kill``, a
    scheduler's preemption) both stop the sweep cleanly."""
    out = tmp_path / "res"
    # a terminal's Ctrl-C reaches a process whose SIGINT is at its default; a shell runs background jobs (`make test
    # &`, nohup) with SIGINT ignored, which the child would inherit and Python would then never raise
    # KeyboardInterrupt: the sweep ran on to the end and the test failed only when run in the background
    proc = subprocess.Popen([sys.executable, "-c", SIGINT_SCRIPT.format(here=str(HERE), out=str(out))],
                            start_new_session=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))

    graph, _ = plan([slow_experiment()], SLOW_SCALE)
    total = {jid: j.config["total_steps"] // 64 for jid, j in graph.jobs.items()}

    def two_running_mid_way() -> bool:
        """Two jobs running, each past its first update and at least 3 updates (of >= 2 ms sleep per step each,
        whatever the load) from its end: neither can finish before the Ctrl-C lands. (Progress alone was not
        enough: under load the test saw the last two jobs near their ends, and the sweep finished first.)"""
        try:
            ev = events(out)
        except (OSError, json.JSONDecodeError):
            return False
        running = {e["job"] for e in ev if e["event"] == "running"} - {e["job"] for e in ev if e["event"] == "done"}
        return len(running) == 2 and all(1 <= len(updates(out / j)) <= total[j] - 3 for j in running)

    t0 = time.time()
    while not two_running_mid_way():
        assert proc.poll() is None, "the sweep ended before two of its jobs were seen running mid-way"
        # a bound on a hang only; under load the two may first be seen mid-way only in a later pair of jobs
        assert time.time() - t0 < 300, "the sweep never had two jobs running mid-way"
        time.sleep(0.02)
    seen = [(e["event"], e["job"].rsplit("/", 3)[-3:], round(e["time"] - t0, 2)) for e in events(out)]
    t_int = time.time() - t0
    if how == "ctrl-c":
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C sends: the whole foreground group, workers included
    else:
        os.kill(proc.pid, signal.SIGTERM)  # the sweep's process only: it stops its workers itself
    code = proc.wait(timeout=30)
    # (the diagnosis if the sweep runs on to the end after the Ctrl-C: it did when SIGINT was inherited ignored)
    assert code == 130, (f"exit {code}; Ctrl-C at {t_int:.2f} s after the events {seen}; events after it: "
                         f"{[(e['event'], round(e['time'] - t0, 2)) for e in events(out)][len(seen):]}")
    stopped = {e["job"] for e in events(out) if e["event"] == "interrupted"}
    assert len(stopped) == 2
    st = json.loads((out / "sweep" / "status.json").read_text())  # says so itself, no repair needed
    assert st["state"] == "interrupted" and st["running"] == [] and set(st["interrupted"]) == stopped
    def sizes() -> dict[str, int | None]:  # None: a job stopped before its first checkpoint is discarded
        return {j: (out / j / "progress.csv").stat().st_size if (out / j / "progress.csv").exists() else None
                for j in stopped}

    before = sizes()
    time.sleep(1.0)
    assert sizes() == before  # no worker goes on writing
    res = Sweep(graph, out, LocalBackend(out, 2)).run()
    assert res.ok and sorted(res.done) == sorted(graph.jobs)
    for job in graph.jobs.values():
        assert updates(out / job.id) == list(range(1, job.config["total_steps"] // 64 + 1)), job.id


STOPPED_SCRIPT = """
import sys
sys.path.insert(0, {here!r})
from toy import SLOW_SCALE, slow_experiment
from hatrl.experiments.suite import run_experiments
res = run_experiments([slow_experiment()], SLOW_SCALE, {out!r}, workers=2, retries=0, quiet=True, report=False)
sys.exit(0 if res.ok else 1)
"""


def _worker_pid(out: Path, jid: str) -> int | None:
    try:
        heads = [ln for ln in (out / "sweep" / "logs" / (jid.replace("/", "__") + ".log")).read_text().splitlines()
                 if ln.startswith("=== ")]
    except OSError:
        return None
    return int(heads[-1].rsplit("(pid ", 1)[1].rstrip(")")) if heads else None


def test_a_worker_stopped_with_sigterm_is_resubmitted_without_using_a_retry(tmp_path):
    """`kill PID` of one local worker is not the job's failure: with --retries 0 the sweep still completes, the
    job recorded lost and resumed from its checkpoint."""
    from hatrl.runs import load_checkpoint

    out = tmp_path / "res"
    proc = subprocess.Popen([sys.executable, "-c", STOPPED_SCRIPT.format(here=str(HERE), out=str(out))],
                            start_new_session=True)
    graph, _ = plan([slow_experiment()], SLOW_SCALE)
    total = {jid: j.config["total_steps"] // 64 for jid, j in graph.jobs.items()}
    victim = None
    t0 = time.time()
    try:
        while victim is None:  # a running job checkpointed at update 2 or later, not near its end
            assert proc.poll() is None, "the sweep ended before a job could be stopped"
            assert time.time() - t0 < 300, "no job got going"  # bounds a hang only
            try:
                ev = events(out)
            except (OSError, json.JSONDecodeError):
                ev = []
            running = {e["job"] for e in ev if e["event"] == "running"} - {e["job"] for e in ev if e["event"] == "done"}
            for jid in running:
                pid = _worker_pid(out, jid)
                if pid is None or len(updates(out / jid)) > total[jid] - 3:
                    continue
                try:
                    at = int(load_checkpoint(out / jid)["engine"]["counters"]["update_idx"])
                except Exception:  # noqa: BLE001 (none yet: look again)
                    continue
                if at >= 2:
                    victim = (jid, at)
                    os.kill(pid, signal.SIGTERM)
                    break
            time.sleep(0.02)
        assert proc.wait(timeout=300) == 0  # ok although --retries 0
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
    jid, at = victim
    seq = [(e["event"], e["attempt"]) for e in events(out) if e["job"] == jid]
    assert seq == [("running", 1), ("lost", 1), ("running", 2), ("done", 2)], seq
    lost = next(e for e in events(out) if e["job"] == jid and e["event"] == "lost")
    assert lost["error"] == "worker stopped by SIGTERM from outside the sweep"
    done = next(e for e in events(out) if e["job"] == jid and e["event"] == "done")
    assert done["resumed_from"] >= at
    assert updates(out / jid) == list(range(1, total[jid] + 1))  # every update once


def test_a_failing_job_is_retried_recorded_and_blocks_only_its_dependents(tmp_path, capsys):
    flaky = register_flaky(tmp_path / "always.txt", fail_first=10**9)
    exp = toy_experiment(source=flaky)  # the pretraining fails, Scratch does not need it
    out = tmp_path / "res"
    res = run_experiments([exp], TOY_SCALE, out, workers=2, retries=1, quiet=True)
    assert res is not None and not res.ok
    pre = {f"runs/pretrain/Flaky/gaussian/256/seed{s}" for s in range(2)}
    assert set(res.failed) == pre and all("fails on purpose" in e for e in res.failed.values())
    assert len(res.blocked) == 4  # the two transfers of each seed
    assert {"runs/scratch/Counter/gaussian/192/seed0", "runs/scratch/Counter/gaussian/192/seed1"} <= set(res.done)
    rec = json.loads((out / "sweep/jobs/runs__pretrain__Flaky__gaussian__256__seed0.json").read_text())
    assert rec["status"] == "failed" and rec["attempts"] == 2 and len(rec["errors"]) == 2
    assert "RuntimeError" in rec["errors"][0]["error"] and "Traceback" in rec["errors"][0]["traceback"]
    assert "fails on purpose" in (out / rec["log"]).read_text()
    assert (out / "report.md").exists()  # the report covers what finished
    assert "jobs failed" in capsys.readouterr().err


def test_a_transient_failure_succeeds_on_retry(tmp_path):
    flaky = register_flaky(tmp_path / "once.txt", fail_first=1)
    exp = toy_experiment(source=flaky, target=flaky)
    scale = dataclasses.replace(TOY_SCALE, seeds=1)
    out = tmp_path / "res"
    graph, _ = plan([exp], scale)
    scratch = next(j for j in graph.jobs.values() if "scratch" in j.id)
    graph.jobs = {scratch.id: scratch}
    res = Sweep(graph, out, LocalBackend(out, 1), retries=1).run()
    assert res.ok
    rec = json.loads((out / "sweep/jobs" / (scratch.id.replace("/", "__") + ".json")).read_text())
    assert rec["status"] == "done" and rec["attempts"] == 2 and len(rec["errors"]) == 1


def test_exit_status_of_the_cli(tmp_path, monkeypatch):
    monkeypatch.setitem(scales.SCALES, "toy", TOY_SCALE)
    monkeypatch.setitem(specs.EXPERIMENTS, "toy", toy_experiment())
    assert main(["experiment", "toy", "--scale", "toy", "--out", str(tmp_path / "ok"), "--quiet"]) == 0
    flaky = register_flaky(tmp_path / "always.txt", fail_first=10**9)
    monkeypatch.setitem(specs.EXPERIMENTS, "toy", toy_experiment(source=flaky))
    assert main(["experiment", "toy", "--scale", "toy", "--out", str(tmp_path / "bad"), "--quiet",
                 "--retries", "0", "--no-report"]) == 1


def test_a_job_locked_by_another_sweep_is_not_run_twice(tmp_path):
    graph, _ = plan([toy_experiment()], TOY_SCALE)
    job = next(iter(graph.jobs.values()))
    with job_lock(tmp_path, job) as got:
        assert got
        assert execute(job, tmp_path)["status"] == BUSY
    assert execute(job, tmp_path)["status"] == "done"


def test_the_scheduler_waits_for_a_job_another_sweep_holds(tmp_path, monkeypatch):
    import threading

    from hatrl.experiments import runner

    monkeypatch.setattr(runner, "BUSY_RETRY_S", 0.2)
    graph, _ = plan([toy_experiment()], TOY_SCALE)
    job = next(iter(graph.jobs.values()))
    graph.jobs = {job.id: job}
    held, release = threading.Event(), threading.Event()

    def other_sweep() -> None:
        with job_lock(tmp_path, job):
            held.set()
            release.wait(5)

    t = threading.Thread(target=other_sweep)
    t.start()
    held.wait(5)
    threading.Timer(1.0, release.set).start()
    buf = io.StringIO()
    res = Sweep(graph, tmp_path, LocalBackend(tmp_path, 1), view=LiveView(stream=buf)).run()
    t.join()
    assert res.ok and buf.getvalue().count("another sweep is running it") == 1
    assert [e["event"] for e in events(tmp_path)] == ["running", "done"]


def test_ray_backend_runs_the_same_sweep(tmp_path):
    ray = pytest.importorskip("ray")
    from hatrl.experiments.backends import RayBackend

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        exp = toy_experiment(source="Pendulum-v1", target="Pendulum-v1")  # Ray workers are not forked: a real id
        out = tmp_path / "res"
        graph, _ = plan([exp], TOY_SCALE)
        res = Sweep(graph, out, RayBackend(out, None, None)).run()
        assert res.ok and sorted(res.done) == sorted(graph.jobs)
        for job in graph.jobs.values():
            assert is_finished(job, out)
        again = Sweep(graph, out, RayBackend(out, None, None)).run()
        assert sorted(again.skipped) == sorted(graph.jobs)

        # a node that does not see the results directory (no shared filesystem there): the job fails at once, with
        # the path and the fix, and creates nothing on that node (simulated: the directory goes after the driver
        # wrote its id; the sweep's own records come back)
        lonely = tmp_path / "lonely"
        be = RayBackend(lonely, None, None)
        shutil.rmtree(lonely, ignore_errors=True)
        job = next(j for j in graph.jobs.values() if "scratch" in j.id)
        graph.jobs = {job.id: job}
        res = Sweep(graph, lonely, be, retries=2).run()
        err = res.failed[job.id]
        assert err.startswith(f"RunDirError: {lonely} is not the driver's results directory on node ")
        assert "mount the shared filesystem" in err
        assert "\n" not in err and not (lonely / job.id).exists()
        assert not (lonely / "sweep" / "logs" / (job.id.replace("/", "__") + ".log")).exists()
        assert [e["event"] for e in events(lonely)] == ["running", "failed"]  # not retried: it would fail again
    finally:
        ray.shutdown()


def test_a_job_on_a_node_without_the_results_directory_fails_with_the_path_and_the_fix(tmp_path):
    from hatrl.experiments.work import execute_logged, results_id

    graph, _ = plan([toy_experiment()], dataclasses.replace(TOY_SCALE, seeds=1))
    job = next(j for j in graph.jobs.values() if "scratch" in j.id)
    out = tmp_path / "res"
    rid = results_id(out)
    assert results_id(out) == rid and len(rid) == 32  # written once, then read
    missing = tmp_path / "not-mounted"
    res = execute_logged(job.to_dict(), str(missing), rid)
    assert res["status"] == "failed" and res["retry"] is False and not missing.exists()
    assert res["error"].startswith(f"RunDirError: {missing} does not exist on node ") and "\n" not in res["error"]
    other = tmp_path / "other"  # a directory at that path, but another one (a node's stale local copy)
    results_id(other)
    res = execute_logged(job.to_dict(), str(other), rid)
    assert f"{other} is not the driver's results directory on node " in res["error"]
    assert not (other / job.id).exists() and not (other / "sweep" / "logs").exists()
    assert execute_logged(job.to_dict(), str(out), rid)["status"] == "done"


class LosingBackend(LocalBackend):
    """Local workers, but the first ``n`` attempts of every job lose their node at once (what the Ray backend
    reports for a NodeDiedError)."""

    LOST = {"status": "failed", "error": "node lost: NodeDiedError: Node IP: 10.0.0.2", "wall_s": 0.0, "lost": True}

    def __init__(self, out: Path, workers: int, n: int) -> None:
        super().__init__(out, workers)
        self.n, self.lost, self.dying = n, {}, []

    def submit(self, job) -> None:
        if self.lost.get(job.id, 0) < self.n:
            self.lost[job.id] = self.lost.get(job.id, 0) + 1
            self.dying.append(job.id)
        else:
            super().submit(job)

    def wait(self, timeout):
        ended, self.dying = [(jid, dict(self.LOST)) for jid in self.dying], []
        return ended + super().wait(0.0 if ended else timeout)


def test_a_job_whose_node_died_is_resubmitted_without_using_a_retry_and_recorded_lost(tmp_path):
    from hatrl.experiments.runner import LOST_RETRIES

    graph, _ = plan([toy_experiment()], dataclasses.replace(TOY_SCALE, seeds=1))
    job = next(j for j in graph.jobs.values() if "scratch" in j.id)
    graph.jobs = {job.id: job}
    buf = io.StringIO()
    res = Sweep(graph, tmp_path / "a", LosingBackend(tmp_path / "a", 1, 1), retries=0,
                view=LiveView(stream=buf, plain_every=0.0)).run()
    assert res.ok and res.done == [job.id]
    assert [(e["event"], e["attempt"]) for e in events(tmp_path / "a")] == [("running", 1), ("lost", 1),
                                                                          ("running", 2), ("done", 2)]
    status = json.loads((tmp_path / "a" / "sweep" / "status.json").read_text())
    assert status["lost"] == [{"job": job.id, "attempt": 1, "error": "node lost: NodeDiedError: Node IP: 10.0.0.2"}]
    assert f"LOST    {job.id} (attempt 1; resubmitted" in buf.getvalue()
    assert "1 lost to dead nodes or stopped workers" in buf.getvalue()
    # a job that loses its node every time (one that brings its node down) fails in the end, and retries count
    res = Sweep(graph, tmp_path / "b", LosingBackend(tmp_path / "b", 1, 10**9), retries=1).run()
    assert res.failed[job.id].startswith("node lost")
    assert [e["event"] for e in events(tmp_path / "b")].count("lost") == LOST_RETRIES
    assert [e["event"] for e in events(tmp_path / "b")].count("failed") == 2  # then 1 + --retries attempts


def test_a_user_error_is_not_retried(tmp_path):
    exp = toy_experiment(source="hatrl_test/Counter-v0", target="hatrl_test/DictCounter-v0")  # obs sizes differ
    graph, _ = plan([exp], dataclasses.replace(TOY_SCALE, seeds=1))
    graph.jobs = {j: job for j, job in graph.jobs.items() if "/256/from" not in j}  # one transfer is enough
    res = Sweep(graph, tmp_path, LocalBackend(tmp_path, 2), retries=3).run()
    transfer = next(j for j in graph.jobs if j.startswith("runs/transfer/"))
    assert list(res.failed) == [transfer] and "ConfigError: cannot transfer" in res.failed[transfer]
    assert [e["event"] for e in events(tmp_path) if e["job"] == transfer] == ["running", "failed"]  # once


def test_a_finished_run_with_another_config_is_reported_not_skipped(tmp_path):
    graph, _ = plan([toy_experiment()], dataclasses.replace(TOY_SCALE, seeds=1))
    job = next(j for j in graph.jobs.values() if "scratch" in j.id)
    graph.jobs = {job.id: job}
    assert Sweep(graph, tmp_path, LocalBackend(tmp_path, 1)).run().ok
    changed = dataclasses.replace(job, config={**job.config, "ppo": {**job.config["ppo"], "lr": 1e-3}})
    graph.jobs = {job.id: changed}  # e.g. a default changed since the results were written
    assert not is_finished(changed, tmp_path)
    res = Sweep(graph, tmp_path, LocalBackend(tmp_path, 1)).run()
    assert "another config" in res.failed[job.id] and "ppo.lr" in res.failed[job.id]


def test_export_copies_results_without_checkpoints_and_keeps_files_of_the_destination(tmp_path, capsys):
    from hatrl.cli import main
    from hatrl.experiments.suite import export_results

    out = tmp_path / "res"
    for rel, text in {"experiments/comparison.json": "{}", "runs/a/seed0/config.json": "{}",
                      "runs/a/seed0/progress.csv": "update,loss\n1,0.12345678901\n2,-3e-09\n",
                      "runs/a/seed0/checkpoint.pt": "x" * 100,
                      "sweep/status.json": "{}", "sweep/results-id": "0" * 32, "sweep/locks/a.lock": "",
                      "sweep/logs/a.log": "log",
                      "sweep/outcomes/a.json": "{}", "report.md": "# r", "figures/f.png": "png"}.items():
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        (out / rel).write_text(text)
    dest = tmp_path / "dest"
    (dest / "NOTES.md").parent.mkdir(parents=True)
    (dest / "NOTES.md").write_text("mine")
    n, _, unfinished = export_results(out, dest)
    assert unfinished == []
    got = sorted(p.relative_to(dest).as_posix() for p in dest.rglob("*") if p.is_file())
    assert got == ["NOTES.md", "experiments/comparison.json", "figures/f.png", "report.md",
                   "runs/a/seed0/config.json", "runs/a/seed0/progress.csv", "sweep/status.json"] and n == 6
    assert (dest / "NOTES.md").read_text() == "mine"
    assert (dest / "runs/a/seed0/progress.csv").read_text() == "update,loss\n1,0.123457\n2,-3e-09\n", "as packed"
    for argv in (["export", str(tmp_path / "nothing"), str(dest)], ["export", str(out), str(out / "inside")]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("hatrl: error:"), err
    assert main(["export", str(out), str(tmp_path / "d2")]) == 0
    assert "exported 6 files" in capsys.readouterr().out


def test_export_leaves_out_the_jobs_a_sweep_started_and_has_not_finished(tmp_path, capsys):
    """A running sweep's finished jobs export as they finish: a job whose last event is ``running``,
    ``interrupted`` or ``failed`` is left out with its job record (what the destination holds of it stays), one
    that ended ``done`` (after an interruption, too) and one without events (imported) are copied, and the CLI
    names what it left out."""
    import json

    from hatrl.cli import main
    from hatrl.experiments.runner import safe_name
    from hatrl.experiments.suite import export_results

    out = tmp_path / "res"
    jobs = {"runs/done/seed0": ["running", "done"], "runs/again/seed0": ["running", "interrupted", "running", "done"],
            "runs/now/seed0": ["running"], "runs/cut/seed0": ["running", "interrupted"],
            "runs/bad/seed0": ["running", "failed"], "runs/imported/seed0": []}
    events = [json.dumps({"time": 0, "job": j, "event": e}) for j, evs in jobs.items() for e in evs]
    files = {"experiments/comparison.json": "{}", "sweep/events.jsonl": "\n".join(events) + '\n{"time": 1, "jo'}
    for j in jobs:
        files[f"{j}/config.json"] = "{}"
        files[f"{j}/progress.csv"] = "update\n1\n"
        files[f"sweep/jobs/{safe_name(j)}.json"] = "{}"
    for rel, text in files.items():
        (out / rel).parent.mkdir(parents=True, exist_ok=True)
        (out / rel).write_text(text)
    dest = tmp_path / "dest"
    (dest / "runs/cut/seed0").mkdir(parents=True)
    (dest / "runs/cut/seed0/progress.csv").write_text("exported before")
    n, _, unfinished = export_results(out, dest)
    assert unfinished == ["runs/bad/seed0", "runs/cut/seed0", "runs/now/seed0"]
    for j in jobs:
        copied = (dest / j / "config.json").exists()
        assert copied == (j not in unfinished), j
        assert (dest / "sweep/jobs" / f"{safe_name(j)}.json").exists() == copied, j
    assert (dest / "runs/cut/seed0/progress.csv").read_text() == "exported before"
    assert n == 2 + 3 * 3  # the manifest, the events; three jobs' config, progress and record
    assert main(["export", str(out), str(tmp_path / "d2")]) == 0
    printed = capsys.readouterr().out
    assert "left out 3 jobs" in printed and "  runs/now/seed0" in printed and "runs/done/seed0" not in printed


def test_the_repository_commits_what_export_writes_and_ignores_the_sweep_directories():
    """An export under results/ is what a clone rebuilds the report from: its runs' progress CSVs and configs must
    not fall under the ignore rule meant for the top-level sweep directory (``runs/`` once matched them too)."""
    root = Path(__file__).resolve().parents[2]
    if not (root / ".git").exists():
        pytest.skip("not a git checkout")

    def ignored(rel: str) -> bool:
        return subprocess.run(["git", "check-ignore", "-q", rel], cwd=root).returncode == 0

    for rel in ("results/standard/runs/pretrain/T/m/2M/seed0/progress.csv",
                "results/quick/runs/transfer/T/m/1M/from-S/seed0/config.json"):
        assert not ignored(rel), rel
    assert ignored("runs/standard/runs/pretrain/T/m/2M/seed0/progress.csv")
    assert ignored("results/standard/runs/pretrain/T/m/2M/seed0/checkpoint.pt")


def test_a_transfer_arm_evaluates_its_final_and_its_pretrained_policy(tmp_path):
    """The comparison's arms evaluate the final policy on the target and the pretrained one on the source task
    (``evaluate-source``); the report tabulates both."""
    from hatrl.experiments.specs import Experiment, transfer_arm
    from hatrl.paper import PAPER_METHODS

    counter = "hatrl_test/Counter-v0"
    exp = Experiment("comparison", "Fig. T", "toy", "toy comparison",
                     lambda s, _m: [transfer_arm(PAPER_METHODS["finetune"], counter, counter, s, panel="Counter")],
                     ("finetune",))
    out = tmp_path / "res"
    graph, _ = plan([exp], TOY_SCALE)
    res = run_experiments([exp], TOY_SCALE, out, workers=2, quiet=True)
    assert res is not None and res.ok
    for kind, of in (("evaluate", "runs/transfer/"), ("evaluate-source", "runs/pretrain/")):
        jobs = [j for j in graph.jobs.values() if j.id.startswith(f"rollouts/{kind}/")]
        assert len(jobs) == TOY_SCALE.seeds
        for j in jobs:
            ro = json.loads((out / j.id / "rollout.json").read_text())
            assert ro["kind"] == kind and ro["run"].startswith(of) and ro["episodes"] == TOY_SCALE.eval_episodes
            assert j.deps == (ro["run"],)
    rep = (out / "report.md").read_text()
    assert "Deterministic evaluation of each final policy" in rep
    assert "Deterministic evaluation of each pretrained policy on its source task" in rep


def test_a_finished_runs_evaluation_runs_before_the_seeds_next_training_job(tmp_path):
    """Within a seed, a ready rollout (seconds) goes before the training jobs still pending (hours): an arm's seed
    is complete, evaluation included, as soon as its run ends, and a sweep's finished arms can be exported whole
    while it runs (before, the evaluations waited for every longer job of their seed)."""
    from hatrl.experiments.specs import Experiment, transfer_arm
    from hatrl.paper import PAPER_METHODS

    counter = "hatrl_test/Counter-v0"
    scale = dataclasses.replace(TOY_SCALE, seeds=1)
    longer = dataclasses.replace(scale, transfer_steps=scale.transfer_steps + 128)
    exp = Experiment("comparison", "Fig. T", "toy", "toy comparison", lambda s, _m: [
        transfer_arm(PAPER_METHODS["finetune"], counter, counter, longer, panel="A"),
        transfer_arm(PAPER_METHODS["finetune"], counter, counter, s, panel="B")], ("finetune",))
    out = tmp_path / "res"
    res = run_experiments([exp], scale, out, workers=1, quiet=True, report=False)
    assert res is not None and res.ok
    started = [e["job"] for e in events(out) if e["event"] == "running"]
    transfers = [j for j in started if j.startswith("runs/transfer/")]
    assert len(transfers) == 2
    first, second = transfers
    evaluation = next(j for j in started if j.startswith("rollouts/evaluate/") and first.split("runs/", 1)[1] in j)
    assert started.index(evaluation) < started.index(second), started
    source_eval = next(j for j in started if j.startswith("rollouts/evaluate-source/"))
    assert started.index(source_eval) < started.index(first), started  # the pretraining's, before any transfer


def test_two_sweeps_into_one_directory_at_once_both_finish_and_run_every_job_once(tmp_path):
    out = tmp_path / "res"
    code = SWEEP_SCRIPT.format(here=str(HERE), out=str(out)).replace("workers=2", "workers=1")
    procs = [subprocess.Popen([sys.executable, "-c", code], start_new_session=True) for _ in range(2)]
    assert [p.wait(timeout=300) for p in procs] == [0, 0]
    graph, _ = plan([slow_experiment()], SLOW_SCALE)
    finished = [e["job"] for e in events(out) if e["event"] == "done"]
    assert sorted(finished) == sorted(graph.jobs)  # each job done once, by one of the two sweeps
    for job in graph.jobs.values():
        assert updates(out / job.id) == list(range(1, job.config["total_steps"] // 64 + 1)), job.id
    assert not list(out.rglob("*.tmp"))


def test_concurrent_writers_never_share_a_temporary_file(tmp_path):
    import threading

    from hatrl.runs import _tmp_path, atomic_write_text

    f = tmp_path / "status.json"
    here = _tmp_path(f)
    child = subprocess.run([sys.executable, "-c", f"from pathlib import Path; from hatrl.runs import _tmp_path; "
                            f"print(_tmp_path(Path({str(f)!r})))"], capture_output=True, text=True, check=True)
    names: list[Path] = []
    t = threading.Thread(target=lambda: names.append(_tmp_path(f)))
    t.start()
    t.join()
    assert len({here, Path(child.stdout.strip()), names[0]}) == 3
    assert all(p.name.endswith(".tmp") and p.parent == tmp_path for p in (here, names[0]))
    here.write_text("another writer's half-written file")  # a rename by us must not take it
    other = _tmp_path(f).with_name(f.name + ".999999-1.tmp")
    other.write_text("x")
    atomic_write_text(f, "{}")
    assert f.read_text() == "{}" and other.read_text() == "x"


def test_the_longest_names_a_sweep_writes_fit_the_file_system_with_their_temporary_files(tmp_path):
    """A transfer variant's evaluation at the standard scale has a job id of ~260 characters: its record, outcome,
    stamp, lock and log names, and the temporary file each atomic write goes through, all fit 255 bytes."""
    import time as _time

    from hatrl.experiments.work import safe_name
    from hatrl.runs import NAME_MAX, _tmp_path, atomic_write_text

    ids = ["rollouts/evaluate/episodes10/transfer/" + "x" * 400 + f"/seed{s}" for s in (0, 1)]
    names = [n for jid in ids for n in (safe_name(jid) + ".json", f"{safe_name(jid)}.{_time.time_ns()}.json",
                                        safe_name(jid) + ".stamp", safe_name(jid) + ".lock", safe_name(jid) + ".log")]
    assert max(len(n.encode()) for n in names) <= NAME_MAX
    tmps = {_tmp_path(tmp_path / n) for n in names}
    assert len(tmps) == len(names) and all(len(p.name.encode()) <= NAME_MAX for p in tmps)
    for n in names:
        atomic_write_text(tmp_path / n, n)  # raised "file name too long" before the temporary names were bounded
        assert (tmp_path / n).read_text() == n
    assert not list(tmp_path.glob("*.tmp"))


def test_seeds_run_apart_and_exported_into_one_directory_make_the_report_of_one_sweep(tmp_path):
    """``--only-seeds``: each part runs its seeds' jobs alone (the manifest still plans every seed); the parts
    exported into one directory give the report and the results of the whole sweep run in one place."""
    from hatrl.analysis.report import write_report
    from hatrl.analysis.results import load_results
    from hatrl.experiments.suite import export_results

    exp = toy_experiment()
    graph, _ = plan([exp], TOY_SCALE)
    whole, merged, exported = tmp_path / "whole", tmp_path / "merged" / "res", tmp_path / "exported" / "res"
    assert run_experiments([exp], TOY_SCALE, whole, workers=2, quiet=True, report=False).ok
    for seed in range(TOY_SCALE.seeds):
        part = tmp_path / f"seed{seed}"
        res = run_experiments([exp], TOY_SCALE, part, workers=2, quiet=True, report=False, only_seeds=[seed])
        assert res.ok and sorted(res.done) == sorted(j for j in graph.jobs if graph.jobs[j].seed == seed)
        assert not any((part / j).exists() for j in graph.jobs if graph.jobs[j].seed != seed)
        manifest = json.loads((part / "experiments" / "toy.json").read_text())
        assert all(sorted(s["seeds"]) == ["0", "1"] for s in manifest["series"])
        export_results(part, merged)
    write_report(merged)
    export_results(whole, exported)  # the same rounding of the progress CSVs
    write_report(exported)

    def finals(out: Path) -> dict:
        return {(s.panel, s.label, seed): r.final_return() for e in load_results(out) for s in e.series
                for seed, r in s.runs.items()}

    got, want = finals(merged), finals(exported)
    assert len(want) == 3 * TOY_SCALE.seeds and got == want

    def report(out: Path) -> str:  # but for the minute it was written and the line on the last sweep (a part)
        text = re.sub(r"on \d{4}-\d\d-\d\d \d\d:\d\d", "", (out / "report.md").read_text())
        return re.sub(r"Last sweep \(.*", "", text)

    assert report(merged) == report(exported)


def test_a_sweep_into_exported_results_runs_what_is_missing_and_refuses_what_needs_their_checkpoints(tmp_path):
    """`hatrl export`'s copy holds finished runs without checkpoints. A sweep into it over more seeds runs the
    new seeds and keeps the exported ones as done; a job there that would start from an exported run's checkpoint
    (here: a rollout whose result is gone) is refused before anything runs, changing nothing (a run without a
    checkpoint once looked unstarted and was trained again over the exported results)."""
    from hatrl.experiments.suite import export_results

    exp, out, dest = toy_experiment(), tmp_path / "res", tmp_path / "exported"
    assert run_experiments([exp], replace_seeds(1), out, workers=2, quiet=True, report=False).ok
    export_results(out, dest)
    gone = next(iter(sorted(dest.glob("runs/transfer/*/*/*/*/seed0"))))
    shutil.move(gone, tmp_path / "aside")
    files = {f: f.read_bytes() for f in dest.rglob("*") if f.is_file()}
    with pytest.raises(ConfigError, match=r"needs the checkpoints of.*--only-seeds; these are of seeds 0\)"):
        run_experiments([exp], TOY_SCALE, dest, workers=2, quiet=True, report=False)
    assert {f: f.read_bytes() for f in dest.rglob("*") if f.is_file()} == files
    shutil.move(tmp_path / "aside", gone)
    files = {f: f.read_bytes() for f in dest.rglob("*") if f.is_file()}
    res = run_experiments([exp], TOY_SCALE, dest, workers=2, quiet=True, report=False)
    graph, _ = plan([exp], TOY_SCALE)
    assert res.ok and sorted(set(res.done) - set(res.skipped)) == sorted(j for j in graph.jobs
                                                                         if graph.jobs[j].seed == 1)
    assert sorted(res.skipped) == sorted(j for j in graph.jobs if graph.jobs[j].seed == 0)
    assert all(f.read_bytes() == b for f, b in files.items() if "sweep" not in f.parts and "experiments" not in f.parts)


def replace_seeds(n: int):
    return dataclasses.replace(TOY_SCALE, seeds=n)


def test_the_sweep_imports_what_its_jobs_run_before_forking_them():
    """The local backend's workers are forked from the sweep's process with the modules its jobs run already
    imported (the rollout jobs' too): a module imported lazily in a worker would be read from the checkout as it
    is then, beside the old modules in memory."""
    code = ("import sys; from hatrl.experiments.backends import _warm_imports; _warm_imports(); "
            "print(all(m in sys.modules for m in ('hatrl.experiments.rollouts', 'hatrl.train', 'hatrl.methods')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "True"


def test_a_run_another_sweep_finishes_lets_this_sweep_run_its_evaluation(tmp_path, monkeypatch):
    """Two sweeps into one directory: the other one holds a run, then finishes it, while this sweep has nothing
    else to do but that run's evaluation, which stands before the run in its order (a seed's rollouts go first).
    The sweep must start the evaluation, not stop with "sweep stalled" (as it did at the end of the
    standard comparison)."""
    import threading

    from hatrl.experiments import runner, work
    from hatrl.experiments.specs import Experiment, transfer_arm
    from hatrl.paper import PAPER_METHODS

    monkeypatch.setattr(runner, "BUSY_RETRY_S", 0.2)
    counter = "hatrl_test/Counter-v0"
    scale = dataclasses.replace(TOY_SCALE, seeds=1)
    exp = Experiment("comparison", "Fig. T", "toy", "toy comparison", lambda s, _m: [
        transfer_arm(PAPER_METHODS["scratch"], None, counter, s, panel="A")], ("scratch",))
    graph, _ = plan([exp], scale)
    run = next(j for j in graph.jobs.values() if j.kind == "train")
    evaluation = next(j for j in graph.jobs.values() if j.kind == "rollout")
    assert evaluation.deps == (run.id,)
    held = threading.Event()

    def other_sweep() -> None:  # what execute() does for the other sweep: the run trained under its lock
        with work.job_lock(tmp_path, run):
            held.set()
            time.sleep(0.5)
            work._train(run, tmp_path)
            work.mark_done(tmp_path, run)

    t = threading.Thread(target=other_sweep)
    t.start()
    held.wait(5)
    buf = io.StringIO()
    res = Sweep(graph, tmp_path, LocalBackend(tmp_path, 1), view=LiveView(stream=buf)).run()
    t.join()
    assert res.ok, buf.getvalue()
    assert res.skipped == [run.id] and res.done == list(graph.jobs)
    assert [(e["job"], e["event"]) for e in events(tmp_path)] == [(evaluation.id, "running"), (evaluation.id, "done")]
