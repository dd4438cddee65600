"""The sweep scheduler: runs a job graph on a backend, idempotently, with retries and a live view.

* **Idempotent, resumable.** At start every job whose results are complete is skipped
  (:func:`hatrl.experiments.work.is_finished`); the others run, and an interrupted one resumes from its checkpoint.
  Killing the sweep at any moment (even SIGKILL: workers die with it) and rerunning the command ends with exactly
  the full set of results, and a finished job never runs twice.
* **Several sweeps into one directory at once** (two commands, one per core; two experiments that share a
  pretraining): each job runs under a lock (:func:`hatrl.experiments.work.job_lock`), a sweep waits for a job
  another one holds and skips it once that one finished it, and the shared files (``sweep/status.json``, the job
  records) are replaced atomically through per-process temporary files (the last writer's status wins).
* **Failures.** A job that fails is recorded (``sweep/jobs/<job>.json``: every attempt's error and traceback
  tail; ``sweep/events.jsonl``) and retried up to ``retries`` more times in this sweep while the others go on
  (not after a :class:`~hatrl.errors.HatrlError`: a bad config or a diverged run fails the same way again);
  the jobs that need it are then reported *blocked*. The sweep's result (and the CLI's exit status) says whether
  everything finished. A rerun tries failed jobs again.
* **Lost nodes** (Ray). A job whose node died under it is not a failure of the job: it is recorded *lost* (event
  ``lost``, listed in ``status.json``'s ``lost``) and resubmitted at once, without using a retry, up to
  :data:`LOST_RETRIES` times; the new attempt resumes from the run's checkpoint on a live node (its ``done``
  event says from which update: ``resumed_from``). So is a local worker stopped from outside with SIGTERM or
  SIGHUP (:data:`~hatrl.experiments.backends.STOP_SIGNALS`).
* **Order.** Seed by seed, and within a seed a ready rollout (an evaluation: seconds) first, then the job heading
  the longest chain of work (a HAT pretraining before a flat one, a pretraining before the Scratch runs): an
  interrupted sweep leaves complete seeds across methods, a finished run is evaluated at once (its arm's seed
  complete, to export while the sweep runs), and the slowest chains do not start last.
* **Live view** (:mod:`hatrl.experiments.status`). Jobs done / running / failed / pending, throughput measured
  from the runs' progress.csv files and the ETA it implies (per method: a HAT update costs ~4x a flat one); also
  written to ``sweep/status.json`` for ``watch cat``, with the sweep's ``state`` (``running``, then ``finished``
  or ``interrupted``) and the ``pid`` and ``host`` of the process that writes it. A sweep killed with SIGKILL
  cannot say it stopped: its file says ``running`` until :func:`~hatrl.experiments.status.read_status` (which the
  next sweep into the directory calls first) sees the process gone and repairs it to ``dead`` (the jobs it was
  running: ``interrupted``).
"""

from __future__ import annotations

import json
import os
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hatrl.experiments.backends import Backend
from hatrl.experiments.costs import THROUGHPUT
from hatrl.experiments.jobs import Job, JobGraph
from hatrl.experiments.status import LiveView, fmt_duration, read_status
from hatrl.experiments.work import BUSY, is_finished, is_locked, last_update, safe_name, sweep_dir
from hatrl.runs import atomic_write_text

BUSY_RETRY_S = 5.0
"""Seconds before a job another sweep holds is tried again."""

LOST_RETRIES = 3
"""Attempts of one job that may lose their node before it counts as failed (a job that brings its node down,
e.g. by exhausting its memory, must not loop)."""


@dataclass
class SweepResult:
    """What a sweep ended with (job ids)."""

    done: list[str] = field(default_factory=list)
    """Finished in this sweep or before it."""
    skipped: list[str] = field(default_factory=list)
    """Already finished when the sweep started (a subset of ``done``)."""
    failed: dict[str, str] = field(default_factory=dict)
    """Job id -> last error, after every retry."""
    blocked: list[str] = field(default_factory=list)
    """Not run because a job they need failed."""
    interrupted: bool = False

    @property
    def ok(self) -> bool:
        return not self.failed and not self.blocked and not self.interrupted


@dataclass
class _State:
    """Where a sweep's loop stands (job ids)."""

    pending: list[str] = field(default_factory=list)
    """Not started (or back for a retry), in priority order."""
    done: set[str] = field(default_factory=set)
    running: set[str] = field(default_factory=set)
    failed: dict[str, str] = field(default_factory=dict)
    """Given up on, with the last error."""
    blocked: set[str] = field(default_factory=set)
    attempts: dict[str, int] = field(default_factory=dict)
    lost: dict[str, int] = field(default_factory=dict)
    """Attempts that lost their node (not counted as retries)."""
    not_before: dict[str, float] = field(default_factory=dict)
    """When a job another sweep holds may be tried again."""
    waiting: set[str] = field(default_factory=set)
    """Jobs another sweep holds, said once."""


class Sweep:
    """Run ``graph`` under results directory ``out`` on ``backend``."""

    def __init__(self, graph: JobGraph, out: Path, backend: Backend, retries: int = 1,
                 view: LiveView | None = None, name: str = "sweep", poll_s: float = 0.5,
                 on_done: Callable[[Job], str | None] | None = None) -> None:
        if retries < 0:
            raise ValueError(f"retries must be >= 0, got {retries}")
        self.graph, self.out, self.backend = graph, Path(out), backend
        self.retries, self.view, self.name, self.poll_s = retries, view or LiveView(quiet=True), name, poll_s
        self.on_done = on_done
        """Called with every job that is finished, at the start (those already were) and as each finishes (e.g.
        packing the pretrainings: :func:`hatrl.experiments.suite.pretraining_packer`); what it returns is shown
        as an event (on stderr too under a quiet view). It runs in the sweep's process, between jobs; an exception
        is said the same way and the sweep goes on."""
        self.dir = sweep_dir(self.out)
        for sub in ("jobs", "logs"):
            (self.dir / sub).mkdir(parents=True, exist_ok=True)
        order = {j: i for i, j in enumerate(graph.jobs)}
        crit = graph.critical_path()
        # the module docstring's order: seed, a rollout before training jobs, the longest chain, the plan's order
        self._priority = {j: (job.seed, job.kind != "rollout", -round(crit[j], 3), order[j])
                          for j, job in graph.jobs.items()}
        self._started: dict[str, tuple[float, int]] = {}  # job -> (time, updates already done at start)
        self._progress: dict[str, int] = {}  # job -> updates done (last poll)
        self._steps_done = 0  # env steps finished in this sweep by ended jobs
        self._work: dict[str, list[float]] = {}  # method -> [env steps, wall seconds] of ended attempts
        self._lost: list[dict[str, Any]] = []  # attempts that lost their node in this sweep
        self._t0 = time.time()

    # ---------------------------------------------------------------- records

    def _record(self, job: Job, status: str, attempt: int | None = None, outcome: dict | None = None) -> None:
        f = self.dir / "jobs" / (safe_name(job.id) + ".json")
        try:
            rec = json.loads(f.read_text())
        except (OSError, json.JSONDecodeError):
            rec = {"id": job.id, "kind": job.kind, "attempts": 0, "errors": []}
        rec.update(status=status, updated=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                   log=str(Path("sweep") / "logs" / (safe_name(job.id) + ".log")))
        if status == "running":
            rec["attempts"] = rec.get("attempts", 0) + 1
        if outcome is not None:
            rec["wall_s"] = outcome.get("wall_s")
            if outcome.get("resumed_from"):
                rec["resumed_from"] = outcome["resumed_from"]
            if outcome.get("cpu_s") is not None:
                rec["cpu_s"] = outcome["cpu_s"]
            if outcome.get("status") == "failed":
                rec["errors"] = (rec.get("errors", []) + [{
                    "attempt": attempt, "time": rec["updated"], "error": outcome.get("error"),
                    "traceback": outcome.get("traceback", "")}])[-5:]
        atomic_write_text(f, json.dumps(rec, indent=1))
        with open(self.dir / "events.jsonl", "a") as fh:
            ev = {"time": time.time(), "job": job.id, "event": status}
            if attempt is not None:
                ev["attempt"] = attempt
            if outcome and outcome.get("error"):
                ev["error"] = outcome["error"]
            if outcome and outcome.get("resumed_from"):
                ev["resumed_from"] = outcome["resumed_from"]
            fh.write(json.dumps(ev) + "\n")

    # ---------------------------------------------------------------- progress

    def _batch(self, job: Job) -> int:
        if not job.config:
            return 0
        return int(job.config["ppo"]["n_steps"]) * int(job.config["n_envs"])

    def _base_updates(self, job: Job) -> int:
        """Updates a job's run starts from: the previous stage's, for an extend job."""
        if job.kind == "extend" and job.extends:
            prev = self.graph.jobs[job.extends]
            return int(prev.config["total_steps"]) // self._batch(prev) if prev.config else 0
        return 0

    def _remaining_steps(self, job: Job) -> int:
        if job.kind == "rollout" or not job.config:
            return job.steps
        done = max(0, self._progress.get(job.id, 0) - self._base_updates(job)) * self._batch(job)
        return max(0, job.steps - done)

    def _poll_progress(self, ids: list[str]) -> None:
        for jid in ids:
            job = self.graph.jobs[jid]
            if job.kind != "rollout":
                self._progress[jid] = last_update(self.out / jid)

    def snapshot(self, done: set[str], running: set[str], failed: dict[str, str], blocked: set[str],
                 pending: list[str]) -> dict[str, Any]:
        self._poll_progress(sorted(running))
        live = sum(max(0, self._progress.get(j, 0) - self._started[j][1]) * self._batch(self.graph.jobs[j])
                   for j in running if j in self._started)
        elapsed = time.time() - self._t0
        measured = self._steps_done + live
        rate = measured / elapsed if elapsed > 5 and measured > 0 else float("nan")
        remaining = sum(self._remaining_steps(self.graph.jobs[j]) for j in list(running) + pending)
        eta = self._eta(running, pending)
        run_info = []
        for j in sorted(running, key=lambda j: self._priority[j]):
            job = self.graph.jobs[j]
            frac = 1.0 - self._remaining_steps(job) / job.steps if job.steps else 0.0
            run_info.append({"job": j, "fraction": round(frac, 3)})
        return {"sweep": self.name, "state": "running", "pid": os.getpid(), "host": socket.gethostname(),
                "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "updated": time.time(), "total": len(self.graph),
                "done": len(done), "running": run_info, "failed": failed, "blocked": len(blocked),
                "lost": self._lost, "pending": len(pending), "steps_per_s": None if rate != rate else round(rate, 1),
                "remaining_steps": remaining, "eta_s": None if eta != eta else round(eta)}

    def _method(self, job: Job) -> str:
        return str(job.config["method"]) if job.config and job.kind != "import" else job.kind

    def _account(self, job: Job) -> None:
        """Add an ended attempt's env steps and wall time to its method's measured per-worker rate."""
        t0 = self._started.get(job.id, (time.time(), 0))[0]
        w = self._work.setdefault(self._method(job), [0.0, 0.0])
        w[0] += self._remaining_from_start(job)
        w[1] += time.time() - t0

    def _eta(self, running: set[str], pending: list[str]) -> float:
        """Seconds left: the remaining env steps of each job at its method's measured per-worker rate (ended and
        running attempts of this sweep), summed and spread over the slots, and never less than the longest
        running job's own remainder. A method not measured yet runs at its :data:`~hatrl.experiments.costs.THROUGHPUT`
        scaled by how fast the measured methods run relative to theirs (the machine's speed, its load)."""
        now = time.time()
        work = {m: list(v) for m, v in self._work.items()}
        for j in running:
            if j in self._started:
                w = work.setdefault(self._method(self.graph.jobs[j]), [0.0, 0.0])
                w[0] += self._remaining_from_start(self.graph.jobs[j])
                w[1] += now - self._started[j][0]
        rates = {m: st / sec for m, (st, sec) in work.items() if st > 0 and sec > 1.0}
        if not rates:
            return float("nan")
        # machine speed relative to the throughput table, from the methods measured so far
        speed = sum(r / THROUGHPUT.get(m, r) for m, r in rates.items()) / len(rates)

        def secs(j: str) -> float:
            job = self.graph.jobs[j]
            m = self._method(job)
            rate = rates.get(m) or speed * THROUGHPUT.get(m, min(THROUGHPUT.values()))
            return self._remaining_steps(job) / rate

        total = sum(secs(j) for j in list(running) + pending)
        longest = max((secs(j) for j in running), default=0.0)
        return max(total / max(1, self.backend.slots), longest)

    def _status_line(self, snap: dict[str, Any]) -> str:
        rate = snap["steps_per_s"]
        running = ", ".join(f"{r['job'].removeprefix('runs/')} {100 * r['fraction']:.0f}%" for r in snap["running"])
        return (f"{self.name}: {snap['done']}/{snap['total']} done, {len(snap['running'])} running, "
                f"{len(snap['failed'])} failed, {snap['blocked']} blocked, "
                + (f"{len(snap['lost'])} lost to dead nodes or stopped workers, " if snap["lost"] else "")
                + f"{snap['pending']} pending | "
                f"{'?' if rate is None else f'{rate:.0f}'} steps/s | "
                f"ETA {fmt_duration(snap['eta_s'] if snap['eta_s'] is not None else float('nan'))}"
                + (f" | {running}" if running else ""))

    def _write_status(self, snap: dict[str, Any]) -> None:
        atomic_write_text(self.dir / "status.json", json.dumps(snap, indent=1))

    # ---------------------------------------------------------------- the loop

    def run(self) -> SweepResult:
        """Run every unfinished job: start what is ready, handle what ended, publish the status; until nothing is
        pending or running, or Ctrl-C (the running jobs stop, and a rerun resumes them)."""
        read_status(self.out)  # a killed sweep's status and job records say so before this one overwrites them
        res = SweepResult()
        st = self._skip_finished(res)
        last_status = 0.0
        try:
            while st.pending or st.running:
                self._start_ready(st, res)
                for jid, outcome in self.backend.wait(self.poll_s):
                    self._ended(st, jid, outcome)
                if time.time() - last_status >= 2.0 or not (st.pending or st.running):
                    self._publish(st)
                    last_status = time.time()
        except KeyboardInterrupt:
            res.interrupted = True
            self._stop(st)
        finally:
            self.view.close()
        res.done = [j for j in self.graph.jobs if j in st.done]
        res.failed = st.failed
        res.blocked = sorted(st.blocked)
        return res

    def _skip_finished(self, res: SweepResult) -> _State:
        """The loop's state at the start: finished jobs done (and skipped), the rest pending in priority order."""
        jobs = self.graph.jobs
        st = _State()
        for jid, job in jobs.items():
            if is_finished(job, self.out):
                st.done.add(jid)
                res.skipped.append(jid)
            elif job.kind != "rollout":
                self._progress[jid] = last_update(self.out / jid)
        if res.skipped:
            self.view.event(f"{self.name}: {len(res.skipped)}/{len(jobs)} jobs already finished, skipped")
        for jid in res.skipped:
            self._after_done(jobs[jid])
        st.pending = sorted((j for j in jobs if j not in st.done), key=lambda j: self._priority[j])
        return st

    def _start_ready(self, st: _State, res: SweepResult) -> None:
        """Submit pending jobs whose dependencies are done, in priority order, while the backend has slots; a job
        another sweep holds waits, one it finished meanwhile is skipped."""
        now = time.time()
        free = self.backend.slots - len(st.running)
        again = True
        while again and free > 0:  # a job another sweep finished makes its dependents ready: pass again, since
            again = False  # they may stand before it in the order (a seed's rollouts go before its training jobs)
            for jid in list(st.pending):
                if free <= 0:
                    break
                job = self.graph.jobs[jid]
                if st.not_before.get(jid, 0) > now or not all(d in st.done for d in job.deps):
                    continue
                if is_locked(self.out, job):  # another sweep into this directory is running it
                    if jid not in st.waiting:
                        st.waiting.add(jid)
                        self.view.event(f"waiting {jid}: another sweep is running it")
                    st.not_before[jid] = now + BUSY_RETRY_S
                    continue
                if is_finished(job, self.out):  # another sweep into this directory finished it meanwhile
                    st.pending.remove(jid)
                    st.done.add(jid)
                    res.skipped.append(jid)
                    self.view.event(f"skipped {jid}: another sweep finished it")
                    again = True
                    continue
                st.pending.remove(jid)
                st.attempts[jid] = st.attempts.get(jid, 0) + 1
                # an extend job's run starts from the copied previous stage: that is not this sweep's work
                self._started[jid] = (now, max(self._progress.get(jid, 0), self._base_updates(job)))
                self._record(job, "running", st.attempts[jid])
                self.backend.submit(job)
                st.running.add(jid)
                free -= 1
        if not st.running and st.pending and not any(st.not_before.get(j, 0) > now for j in st.pending):
            # nothing can start (should not happen: failures block their dependents)
            raise RuntimeError(f"sweep stalled with pending jobs {st.pending[:3]}...")

    def _ended(self, st: _State, jid: str, outcome: dict[str, Any]) -> None:
        """One job's attempt ended: done, busy (another sweep holds it: back to pending), lost with its node
        (resubmitted without using a retry), or failed (retried, or given up with its dependents blocked)."""
        st.running.discard(jid)
        job = self.graph.jobs[jid]
        attempt = st.attempts[jid]
        if outcome.get("status") == "done":
            st.done.add(jid)
            self._close_attempt(job)
            self._record(job, "done", attempt, outcome)
            resumed = f", resumed from update {outcome['resumed_from']}" if outcome.get("resumed_from") else ""
            self.view.event(f"done    {jid} ({fmt_duration(outcome.get('wall_s') or 0.0)}{resumed})")
            self._after_done(job)
        elif outcome.get("status") == BUSY:  # locked between our check and the worker's start (the job's record
            # says "running": it is, in the other sweep, which records its end)
            st.attempts[jid] -= 1
            st.not_before[jid] = time.time() + BUSY_RETRY_S
            self._insert(st.pending, jid)
        elif outcome.get("lost") and st.lost.get(jid, 0) < LOST_RETRIES:
            st.lost[jid] = st.lost.get(jid, 0) + 1
            self._close_attempt(job)
            self._record(job, "lost", attempt, outcome)
            self._lost.append({"job": jid, "attempt": attempt, "error": outcome.get("error")})
            self.view.event(f"LOST    {jid} (attempt {attempt}; resubmitted, it resumes from its "
                            f"checkpoint): {outcome.get('error')}")
            self._started.pop(jid, None)
            self._insert(st.pending, jid)
        else:
            err = outcome.get("error") or "unknown error"
            self._close_attempt(job)
            self._record(job, "failed", attempt, outcome)
            if attempt - st.lost.get(jid, 0) <= self.retries and outcome.get("retry", True):
                self.view.event(f"FAILED  {jid} (attempt {attempt}, will retry): {err}")
                self._started.pop(jid, None)
                self._insert(st.pending, jid)
            else:
                st.failed[jid] = err
                down = self.graph.downstream(jid)
                st.blocked |= down
                for b in down:
                    if b in st.pending:
                        st.pending.remove(b)
                        self._record(self.graph.jobs[b], "blocked")
                self.view.event(f"FAILED  {jid} (attempt {attempt}, giving up; "
                                f"{len(down)} dependent jobs blocked): {err}")

    def _after_done(self, job: Job) -> None:
        if self.on_done is None:
            return
        try:
            msg = self.on_done(job)
        except Exception as e:  # (a full disk, a destination taken meanwhile): said, and the sweep goes on
            msg = f"{job.id}: after it finished: {type(e).__name__}: {e}"
        if msg:
            self.view.event(msg)
            if self.view.quiet:  # (a background sweep's packs, and what was not packed, are said all the same)
                print(msg, file=sys.stderr, flush=True)

    def _close_attempt(self, job: Job) -> None:
        """Count an ended attempt's work: its last progress, its env steps, its method's measured rate."""
        self._poll_progress([job.id])
        self._steps_done += self._remaining_from_start(job)
        self._account(job)

    def _publish(self, st: _State) -> None:
        """``sweep/status.json`` and the live view's status line."""
        snap = self.snapshot(st.done, st.running, st.failed, st.blocked, st.pending)
        finished = not (st.pending or st.running)
        if finished:
            snap["state"] = "finished"
        self._write_status(snap)
        self.view.status(self._status_line(snap), force=finished)

    def _stop(self, st: _State) -> None:
        """Ctrl-C: stop the running jobs, record them interrupted, and say so in the status."""
        self.view.event(f"{self.name}: interrupted; stopping {len(st.running)} running jobs (rerun to resume)")
        self.backend.shutdown()
        for jid in st.running:
            self._record(self.graph.jobs[jid], "interrupted")
        snap = self.snapshot(st.done, set(), st.failed, st.blocked, sorted(set(st.pending) | st.running))
        self._write_status({**snap, "state": "interrupted", "interrupted": sorted(st.running)})

    def _remaining_from_start(self, job: Job) -> int:
        start = self._started.get(job.id, (0.0, 0))[1]
        if job.kind not in ("train", "extend"):  # a rollout's steps are not updates; an import trains nothing
            return 0
        return max(0, self._progress.get(job.id, 0) - start) * self._batch(job)

    def _insert(self, pending: list[str], jid: str) -> None:
        pending.append(jid)
        pending.sort(key=lambda j: self._priority[j])
