"""One writer per run directory (:mod:`hatrl.lock`): a second `hatrl train`/`transfer`/`pack` into a run another
process holds gets one line, a non-zero exit, and changes nothing; the lock dies with its holder."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from hatrl.analysis.curves import read_progress
from hatrl.cli import main
from hatrl.lock import is_locked, run_lock

TINY = ["--n-steps", "64", "--n-epochs", "2", "--minibatch-size", "32", "--checkpoint-every", "1", "--quiet",
        "--tensorboard", "false"]
HOLD = """
import sys, time
from hatrl.lock import run_lock
with run_lock(sys.argv[1], create=False):
    print("held", flush=True)
    time.sleep(120)
"""


@pytest.fixture
def holder():
    """``hold(path)``: another process holds ``path``'s lock until the test ends (or it is killed)."""
    procs = []

    def hold(path: Path) -> subprocess.Popen:
        p = subprocess.Popen([sys.executable, "-c", HOLD, str(path)], stdout=subprocess.PIPE, text=True)
        procs.append(p)
        assert p.stdout is not None and p.stdout.readline().strip() == "held"
        return p

    yield hold
    for p in procs:
        p.kill()
        p.wait()


def _snapshot(d: Path) -> dict[str, tuple[int, bytes]]:
    return {f.name: (f.stat().st_mtime_ns, f.read_bytes()) for f in sorted(d.iterdir())}


def _train(out: Path, *extra: str, steps: int = 128) -> list[str]:
    return ["train", "--task", "hatrl_test/Counter-v0", "--steps", str(steps), "--out", str(out), *TINY, *extra]


def test_a_second_writer_is_refused_in_one_line_and_changes_nothing(tmp_path, capsys, holder):
    run = tmp_path / "run"
    assert main(_train(run, steps=64 * 2)) == 0
    before = _snapshot(run)
    p = holder(run)
    assert is_locked(run) and str(p.pid) in is_locked(run)
    for argv in (_train(run, "--resume", steps=64 * 4), _train(run)):
        capsys.readouterr()
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "Traceback" not in err, err
        assert f"{run} is in use by another hatrl process (pid {p.pid}" in err and "--resume" in err, err
        assert _snapshot(run) == before  # nothing read-modified, nothing discarded, nothing appended
    # an empty --out someone else holds: refused, and left as it was (not trained into, not removed)
    empty = tmp_path / "empty"
    empty.mkdir()
    holder(empty)
    assert main(_train(empty)) == 2 and "is in use by another hatrl process" in capsys.readouterr().err
    assert empty.is_dir() and not any(empty.iterdir())
    # the lock dies with its holder, whatever kills it: the run then continues
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert is_locked(run) is None
    assert main(_train(run, "--resume", steps=64 * 4)) == 0
    assert (run / "progress.csv").read_text().count("\n") == 1 + 4


def test_two_trainings_started_at_once_into_one_out_one_wins_the_other_touches_nothing(tmp_path):
    """The race of the hostile pass: both start before either wrote anything. Exactly one trains; the other
    exits 2 with the one line, and the winner's run is complete with every update once."""
    out = tmp_path / "r"
    argv = [sys.executable, "-m", "hatrl.cli", "train", "--task", "Pendulum-v1", "--steps", str(64 * 6), "--out",
            str(out), *TINY]
    procs = [subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    results = [(p.wait(120), *p.communicate()) for p in procs]
    codes = sorted(code for code, _, _ in results)
    assert codes == [0, 2], results
    err = next(e for code, _, e in results if code == 2)
    assert "is in use by another hatrl process" in err and "Traceback" not in err, err
    assert [int(u) for u in read_progress(out)["update"]] == list(range(1, 7))
    assert (out / "config.json").exists() and (out / "checkpoint.pt").exists()


def test_pack_refuses_a_run_while_another_process_trains_it(tmp_path, capsys, holder):
    run = tmp_path / "run"
    assert main(_train(run, steps=64 * 2)) == 0
    holder(run)
    capsys.readouterr()
    assert main(["pack", str(run), str(tmp_path / "packed")]) == 2
    err = capsys.readouterr().err
    assert "is in use by another hatrl process" in err and "pack it when that process has ended" in err, err
    assert not (tmp_path / "packed").exists() and not list(tmp_path.glob(".packed*"))


def test_a_refused_fresh_run_leaves_no_directory_behind(tmp_path, capsys):
    """The lock creates a missing --out (and parents) to hold it; a run refused before writing removes them."""
    out = tmp_path / "a" / "b" / "run"
    assert main(_train(out, "--policy-kwargs", '{"no_such_size": 1}')) == 2  # refused inside train()
    assert not (tmp_path / "a").exists()
    with run_lock(out):
        assert out.is_dir()
    assert not (tmp_path / "a").exists()
    os.makedirs(out)
    with run_lock(out):
        pass
    assert out.is_dir()  # not made by the lock: kept
