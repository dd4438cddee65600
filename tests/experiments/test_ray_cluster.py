"""The Ray backend on a real two-node cluster on this machine (a head and a worker node, separate processes,
loopback only): a node lost while it runs a job."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from toy import TOY_SCALE, toy_experiment

from hatrl.analysis.curves import read_progress
from hatrl.errors import CheckpointError
from hatrl.experiments.backends import LocalBackend
from hatrl.experiments.jobs import plan
from hatrl.experiments.runner import Sweep
from hatrl.runs import load_checkpoint

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="finds the cluster's processes in /proc")

HERE = Path(__file__).resolve().parent
# Ray replaces 127.0.0.1 by this machine's outward address wherever it meets it (`ray start --node-ip-address`,
# `ray.init(address=...)`), unless RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0, which also makes `ray start` refuse to
# add a worker node. So the sweep and every process a node starts get the variable, and `ray start` itself runs
# without it but keeps 127.0.0.1 as given: the whole cluster stays on the loopback.
LOOPBACK_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
RAY_START = """
import os, sys
import ray._private.ray_constants  # reads the variable now (unset: a worker node may join)
import ray._private.services as services
services.resolve_ip_for_localhost = lambda host: host
os.environ.update({env!r})  # for the raylet, its workers and agents
from ray.scripts.scripts import main
sys.argv = ["ray", "start", *sys.argv[1:]]
main()
"""
TIMEOUT_S = 300.0
"""Bound on the whole test (cluster start, both sweeps, the loss and its detection): only a hang reaches it. What
the test waits for are conditions (a node up, a checkpoint written), never a time."""

PENDULUM = "Pendulum-v1"  # Ray workers are not forked from the test: a task every process has registered
FAULT_SCALE = dataclasses.replace(TOY_SCALE, seeds=1, pretrain_steps=64 * 30, transfer_steps=64 * 20)


def fault_experiment():
    return toy_experiment(source=PENDULUM, target=PENDULUM, name="fault")


SWEEP_SCRIPT = """
import sys
sys.path.insert(0, {here!r})
import test_ray_cluster as t
from hatrl.cli import main
from hatrl.experiments import scales, specs
scales.SCALES["fault"] = t.FAULT_SCALE
specs.EXPERIMENTS["fault"] = t.fault_experiment()
sys.exit(main(["experiment", "fault", "--scale", "fault", "--out", {out!r}, "--backend", "ray",
               "--address", {address!r}, "--workers", "2", "--retries", "0", "--no-report"]))
"""


def _bindable(port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


_TAKEN: set[int] = set()
"""Ports this module has handed out (the ephemeral ports the kernel offers lie close together, so a worker port
range drawn near them would overlap another component's port: Ray then refuses to start)."""


def _free_ports(n: int, block: int = 1) -> list[int]:
    """``n`` free ports, or (``block > 1``) the first of ``block`` consecutive free ones, none handed out before."""
    got: list[int] = []
    while len(got) < n:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        span = range(base, base + block)
        if base + block <= 65536 and not _TAKEN.intersection(span) and all(_bindable(q) for q in span[1:]):
            _TAKEN.update(span)
            got.append(base)
    return got


def _pids_under(root: str) -> list[int]:
    """Processes whose command line names ``root`` (every process of a Ray node started with that temp dir)."""
    pids = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit() or int(p.name) == os.getpid():
            continue
        try:
            cmd = (p / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if root in cmd:
            pids.append(int(p.name))
    return pids


def _token_auth() -> bool:
    """Whether this Ray starts clusters with token authentication (2.61 does by default; older ones lack it)."""
    try:
        from ray._raylet import AuthenticationMode, get_authentication_mode
    except ImportError:
        return False
    return get_authentication_mode() == AuthenticationMode.TOKEN


class Cluster:
    """A head and ``workers`` worker nodes, each ``ray start --block`` in a process group of its own, 1 CPU each,
    every address 127.0.0.1, every port chosen free, every node with a temp dir of its own under ``root``."""

    def __init__(self, root: str) -> None:
        self.root = root
        self.procs: dict[str, subprocess.Popen] = {}
        self.port = _free_ports(1)[0]
        self.address = f"127.0.0.1:{self.port}"

    def _start(self, name: str, args: list[str]) -> None:
        tmp = os.path.join(self.root, name)
        os.makedirs(tmp)
        ports = _free_ports(8)
        ports[2] = _free_ports(1, block=21)[0]  # the worker port range, apart from every other port
        cmd = [sys.executable, "-c", RAY_START.format(env=LOOPBACK_ENV), "--block", "--node-ip-address",
               "127.0.0.1", "--num-cpus", "1", "--temp-dir", tmp, "--disable-usage-stats",
               "--node-manager-port", str(ports[0]), "--object-manager-port", str(ports[1]),
               "--min-worker-port", str(ports[2]), "--max-worker-port", str(ports[2] + 20),
               "--dashboard-agent-listen-port", str(ports[3]), "--dashboard-agent-grpc-port", str(ports[4]),
               "--runtime-env-agent-port", str(ports[5]), "--metrics-export-port", str(ports[6]),
               "--dashboard-port", str(ports[7]), *args]
        log = open(os.path.join(self.root, f"{name}.out"), "w")  # noqa: SIM115 (the process's lifetime)
        env = {k: v for k, v in os.environ.items() if k not in LOOPBACK_ENV}
        self.procs[name] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                                            env=env)

    def start(self) -> None:
        # Ray >= 2.61 starts a cluster with token authentication, and `ray start` refuses to without a token (a
        # local Ray instance makes one itself, so it depends on which test ran first): the one token every node of
        # this one-machine cluster and the driver read, ~/.ray/auth_token, made now if it is not there yet
        if _token_auth():
            subprocess.run([str(Path(sys.executable).with_name("ray")), "get-auth-token", "--generate"],
                           check=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        self._start("head", ["--head", "--port", str(self.port), "--include-dashboard", "false",
                             "--ray-client-server-port", str(_free_ports(1)[0])])
        self._wait_started("head")
        self._start("worker", ["--address", self.address])
        self._wait_started("worker")

    def _wait_started(self, name: str, timeout: float = 120.0) -> None:
        t0 = time.time()
        out = Path(self.root) / f"{name}.out"
        while "Ray runtime started" not in out.read_text():
            assert self.procs[name].poll() is None, f"ray start ({name}) exited:\n{out.read_text()}"
            assert time.time() - t0 < timeout, f"ray start ({name}) not up in {timeout} s:\n{out.read_text()}"
            time.sleep(0.2)

    def raylet(self, name: str) -> int:
        tmp = os.path.join(self.root, name)
        pids = [p for p in _pids_under(tmp) if "raylet/raylet" in Path(f"/proc/{p}/cmdline").read_bytes().decode()
                .split("\0")[0]]
        assert len(pids) == 1, pids
        return pids[0]

    def stop(self) -> None:
        for p in self.procs.values():
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
        for pid in _pids_under(self.root):  # anything of ours that left the process groups
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        for p in self.procs.values():
            p.wait(10)


@contextlib.contextmanager
def cluster() -> Iterator[Cluster]:
    root = tempfile.mkdtemp(prefix="hatrl-ray-", dir="/tmp")  # short: Ray's socket paths must fit 107 bytes
    c = Cluster(root)
    try:
        c.start()
        yield c
    finally:
        c.stop()
        shutil.rmtree(root, ignore_errors=True)


def events(out: Path) -> list[dict]:
    try:
        return [json.loads(line) for line in (out / "sweep" / "events.jsonl").read_text().splitlines()]
    except (OSError, json.JSONDecodeError):
        return []


def updates(run: Path) -> int:
    try:
        return len(read_progress(run)["update"])
    except (OSError, ValueError, KeyError):
        return 0


def checkpointed(run: Path) -> int:
    """The update of ``run``'s checkpoint, what a resume starts from (0 while it has none). Not the rows of
    progress.csv: a row is written before its update's checkpoint, so a run with 2 rows may still resume from 1,
    and under load it is killed there often enough to matter."""
    try:
        return int(load_checkpoint(run)["engine"]["counters"]["update_idx"])
    except (CheckpointError, KeyError):  # none yet (a checkpoint is renamed into place whole: never torn)
        return 0


def _job_pid(out: Path, jid: str) -> int | None:
    log = out / "sweep" / "logs" / (jid.replace("/", "__") + ".log")
    try:
        heads = [line for line in log.read_text().splitlines() if line.startswith("=== ")]
    except OSError:
        return None
    return int(heads[-1].rsplit("(pid ", 1)[1].rstrip(")")) if heads else None


def _parent(pid: int) -> int | None:
    try:
        return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
    except (OSError, ValueError, IndexError):
        return None


def _alive(pids: list[int]) -> list[int]:
    """Those of ``pids`` that still run (zombies, dead but not yet reaped, do not)."""
    out = []
    for pid in pids:
        try:
            if Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z":
                out.append(pid)
        except OSError:
            pass
    return out


TIMING_COLUMNS = ("sps", "rollout_s", "update_s")


def test_a_sweep_survives_losing_a_node_mid_job_and_its_results_equal_a_sweep_that_lost_nothing(tmp_path):
    """Kill the worker node's raylet (SIGKILL) while a job runs there: the job is recorded lost, resubmitted
    without using a retry (``--retries 0``), resumes from its checkpoint on the head node, and every job's results
    equal those of a sweep that lost nothing, update for update."""
    t0 = time.time()
    out = tmp_path / "res"
    graph, _ = plan([fault_experiment()], FAULT_SCALE)
    total = {jid: j.config["total_steps"] // 64 for jid, j in graph.jobs.items()}
    with cluster() as c:
        worker_raylet = c.raylet("worker")
        code = SWEEP_SCRIPT.format(here=str(HERE), out=str(out), address=c.address)
        log = open(tmp_path / "sweep.out", "w")  # noqa: SIM115 (closed with the process)
        sweep = subprocess.Popen([sys.executable, "-c", code], stdout=log, stderr=subprocess.STDOUT,
                                 start_new_session=True, env={**os.environ, **LOOPBACK_ENV})
        try:
            # (job, its checkpoint's update before the kill): a job of the worker node, checkpointed at update 2
            # or later, far from its end. Checkpoints only move forward, so the job resumes from this update or
            # a later one, however late the kill lands.
            victim = None
            while victim is None:
                assert sweep.poll() is None, (tmp_path / "sweep.out").read_text()
                assert time.time() - t0 < TIMEOUT_S, "no job on the worker node got going"
                for jid in {e["job"] for e in events(out) if e["event"] == "running"}:
                    pid = _job_pid(out, jid)
                    if pid is None or _parent(pid) != worker_raylet or updates(out / jid) >= total[jid] - 5:
                        continue
                    n = checkpointed(out / jid)
                    if n >= 2:
                        victim, victim_pid, rows = (jid, n), pid, updates(out / jid)
                        break
                time.sleep(0.02)
            # A lost node loses its processes too: kill its raylet and the job's worker together. (The raylet
            # alone leaves the orphaned worker training, and on an idle machine it finished the job before Ray
            # noticed the node was gone, which the sweep then rightly recorded as done.)
            os.kill(worker_raylet, signal.SIGKILL)
            with contextlib.suppress(ProcessLookupError):
                os.kill(victim_pid, signal.SIGKILL)
            t_kill = time.time() - t0
            rc = sweep.wait(max(1.0, TIMEOUT_S - (time.time() - t0)))
        finally:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(sweep.pid, signal.SIGKILL)
            log.close()
    t_end = time.time() - t0
    assert not _alive(_pids_under(c.root)), "a process of the cluster outlived the test"
    text = (tmp_path / "sweep.out").read_text()
    assert rc == 0, text
    jid, n_kill = victim
    print(f"\nkilled the worker node at {t_kill:.1f} s, {jid} checkpointed at update {n_kill} ({rows} rows in its "
          f"progress.csv); the sweep ended at {t_end:.1f} s")

    # the records say what happened
    ev = [e for e in events(out) if e["job"] == jid]
    seq = [(e["event"], e["attempt"]) for e in ev]  # ("running", 2) twice if the lost worker held its lock a while
    assert seq[:2] == [("running", 1), ("lost", 1)] and set(seq[2:-1]) == {("running", 2)} and seq[-1] == ("done", 2)
    assert ev[1]["error"].startswith("node lost: NodeDiedError") and "127.0.0.1" in ev[1]["error"]
    assert ev[-1]["resumed_from"] >= n_kill  # resumed from its checkpoint, not from scratch
    status = json.loads((out / "sweep" / "status.json").read_text())
    assert status["done"] == len(graph) and [(x["job"], x["attempt"]) for x in status["lost"]] == [(jid, 1)]
    rec = json.loads((out / "sweep" / "jobs" / (jid.replace("/", "__") + ".json")).read_text())
    assert rec["status"] == "done" and rec["attempts"] == sum(e == "running" for e, _ in seq)
    assert rec["resumed_from"] == ev[-1]["resumed_from"]
    assert [e["attempt"] for e in rec["errors"]] == [1] and rec["errors"][0]["error"] == ev[1]["error"]
    assert f"LOST    {jid} (attempt 1; resubmitted" in text and f"resumed from update {ev[-1]['resumed_from']}" in text
    assert all(e["event"] in ("running", "done") for e in events(out) if e["job"] != jid)

    # every job's results equal a sweep's that lost nothing (local workers), update for update
    ref = tmp_path / "ref"
    assert Sweep(graph, ref, LocalBackend(ref, 2)).run().ok
    for j in graph.jobs:
        a, b = read_progress(out / j), read_progress(ref / j)
        assert list(a["update"]) == list(range(1, total[j] + 1)), j  # every update once: resumed, not redone
        for col in a:
            if col not in TIMING_COLUMNS:
                assert np.array_equal(a[col], b[col], equal_nan=col != "phase"), (j, col)
