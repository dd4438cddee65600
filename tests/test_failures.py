"""Every failure is one clear line, and nothing it leaves behind blocks the retry: bad task kwargs,
runs that die before their first checkpoint, read-only and full file systems, malformed command lines."""

from __future__ import annotations

import builtins
import errno
import io
import json
import os
from pathlib import Path

import pytest
import torch

from hatrl.cli import main
from hatrl.config import TrainConfig
from hatrl.runs import CHECKPOINT, RunDir, load_checkpoint

TINY = ["--n-steps", "64", "--n-envs", "1", "--n-epochs", "2", "--minibatch-size", "32", "--checkpoint-every", "1",
        "--quiet", "--tensorboard", "false"]  # one env whatever the preset's count: a 64-step update


def run_cli(args, capsys):
    code = main([str(a) for a in args])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def train_args(out, *extra, task="InvertedPendulum-v5", steps=256):
    return ["train", "--task", task, "--steps", steps, "--out", out, *TINY, *extra]


def assert_one_line(err: str, *needles: str) -> None:
    assert err.count("\n") == 1 and err.startswith("hatrl: error: ") and "Traceback" not in err, err
    for n in needles:
        assert n in err, err


# ---------------------------------------------------------------- task kwargs


@pytest.mark.parametrize("task,kwargs,needle", [
    ("hatrl/AntContinuousGoal-v0", '{"goal_radius": -1}', "goal_radius must be > 0"),
    ("hatrl/AntContinuousGoal-v0", '{"goal_radius": NaN}', "goal_radius must be > 0"),
    ("hatrl/AntContinuousGoal-v0", '{"goal_arc": [1]}', "goal_arc must be a pair"),
    ("hatrl/WalkerTerrain-v0", '{"slope_range_deg": [20, 10]}', "slope_range_deg=[20, 10] is inverted"),
    ("HalfCheetah-v5", '{"ctrl_cost_weight": "x"}', "first reset and step"),
])
def test_a_task_kwarg_it_cannot_run_with_is_one_line_and_leaves_no_directory(tmp_path, capsys, task, kwargs,
                                                                             needle):
    out = tmp_path / "run"
    code, _, err = run_cli(train_args(out, "--env-kwargs", kwargs, task=task, steps=64), capsys)
    assert code == 2
    assert_one_line(err, f"bad --env-kwargs for {task}", needle)
    assert not out.exists()


def test_a_run_that_dies_before_its_first_checkpoint_leaves_nothing_that_blocks_the_retry(tmp_path, capsys,
                                                                                          monkeypatch):
    from hatrl.algos.ppo import PPO

    out = tmp_path / "run"
    real = PPO.iterate

    def crash(self):
        raise RuntimeError("a crash in the first update")

    monkeypatch.setattr(PPO, "iterate", crash)
    with pytest.raises(RuntimeError, match="first update"):
        main([str(a) for a in train_args(out)])
    assert not out.exists()
    monkeypatch.setattr(PPO, "iterate", real)
    code, _, err = run_cli(train_args(out), capsys)
    assert code == 0, err


def test_resume_starts_over_a_run_killed_before_its_first_checkpoint(tmp_path, capsys):
    """What a kill -9 before the first checkpoint leaves (config.json, an empty progress.csv): the corrected
    command without --resume says what to do, and with it starts over with the new options."""
    out = tmp_path / "run"
    bad = TrainConfig(task="HalfCheetah-v5", total_steps=2048, env_kwargs={"ctrl_cost_weight": "x"})
    run = RunDir.create(out, bad)
    run.open_progress(keep_updates=0)
    run.close()
    code, _, err = run_cli(train_args(out, task="HalfCheetah-v5", steps=128), capsys)
    assert code == 2
    assert_one_line(err, "stopped before its first checkpoint", "--resume")
    code, _, err = run_cli(train_args(out, "--resume", task="HalfCheetah-v5", steps=128), capsys)
    assert code == 0, err
    saved = json.loads((out / "config.json").read_text())["config"]
    assert saved["env_kwargs"] == {} and saved["total_steps"] == 128
    assert load_checkpoint(out)["engine"]["counters"]["update_idx"] == 2


def test_a_finished_run_without_its_checkpoint_is_kept_not_trained_over(tmp_path, capsys):
    """A run as `hatrl export` copies it (config.json, the whole progress.csv, no checkpoint) is not a run killed
    before its first checkpoint: neither the command nor --resume discards it or trains into it."""
    out = tmp_path / "run"
    code, _, err = run_cli(train_args(out, steps=128), capsys)
    assert code == 0, err
    (out / CHECKPOINT).unlink()
    before = {f.name: f.read_bytes() for f in out.iterdir()}
    for extra in ((), ("--resume",)):
        code, _, err = run_cli(train_args(out, *extra, steps=128), capsys)
        assert code == 2
        assert_one_line(err, "finished run's results without its checkpoint", "another --out")
        assert {f.name: f.read_bytes() for f in out.iterdir()} == before
    # one update short of its budget, it is a run killed before its first checkpoint again: --resume starts over
    lines = (out / "progress.csv").read_text().splitlines(keepends=True)
    (out / "progress.csv").write_text("".join(lines[:-1]))
    code, _, err = run_cli(train_args(out, "--resume", steps=128), capsys)
    assert code == 0, err
    assert load_checkpoint(out)["engine"]["counters"]["update_idx"] == 2


# ---------------------------------------------------------------- file systems


def _refusing(root: Path, err: int, real=builtins.open):
    """An ``open`` that refuses (``err``) to write anything under ``root``, as a read-only mount does."""

    def fake(file, mode="r", *args, **kwargs):
        if isinstance(file, str | os.PathLike) and Path(file).is_relative_to(root) and set(mode) & set("wax+"):
            raise OSError(err, os.strerror(err), str(file))
        return real(file, mode, *args, **kwargs)

    return fake


def read_only(monkeypatch, root: Path) -> None:
    """Make ``root`` behave as a read-only file system for this process (the tests run as root, for whom chmod
    does not take write permission away)."""
    fake = _refusing(root, errno.EROFS)
    monkeypatch.setattr(builtins, "open", fake)
    monkeypatch.setattr(io, "open", fake)  # pathlib's write_text
    real_mkdir = os.mkdir

    def mkdir(path, *args, **kwargs):
        if Path(path).is_relative_to(root):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))
        return real_mkdir(path, *args, **kwargs)

    monkeypatch.setattr(os, "mkdir", mkdir)


def test_out_on_a_read_only_file_system_is_one_line_naming_the_path(tmp_path, capsys, monkeypatch):
    ro = tmp_path / "ro"
    ro.mkdir()
    read_only(monkeypatch, ro)
    code, _, err = run_cli(train_args(ro / "runs" / "a"), capsys)
    assert code == 2
    assert_one_line(err, "read-only file system", str(ro / "runs" / "a"))


def test_evaluate_on_a_read_only_run_directory_fails_before_running_an_episode(tmp_path, capsys, monkeypatch):
    import hatrl.evaluation

    run = tmp_path / "run"
    assert run_cli(train_args(run), capsys)[0] == 0
    ran = []
    real = hatrl.evaluation.evaluate_policy
    monkeypatch.setattr(hatrl.evaluation, "evaluate_policy", lambda *a, **k: ran.append(1) or real(*a, **k))
    read_only(monkeypatch, run)
    code, _, err = run_cli(["evaluate", run, "--episodes", "2"], capsys)
    assert code == 2
    assert_one_line(err, "read-only file system", str(run / "eval.json"))
    assert not ran and not (run / "eval.json").exists()


class SmallDisk:
    """Every file opened for writing under ``root`` shares ``capacity`` bytes (what is already there counts):
    a write that does not fit writes what fits, then raises ENOSPC, as a full disk does."""

    def __init__(self, root: Path, capacity: int, fills_at_checkpoint: int | None = None) -> None:
        """``fills_at_checkpoint=n``: the disk is roomy until the n-th checkpoint write begins, then holds only
        what is on it plus a few bytes, so that write fails whatever the files' sizes (a capacity computed from a
        reference run's sizes was off by the few bytes that timings and paths vary by, and failed one update
        early on another machine)."""
        self.root, self.capacity, self.real = root, capacity, builtins.open
        self.fills_at, self.checkpoint_writes = fills_at_checkpoint, 0

    def used(self) -> int:
        return sum(f.stat().st_size for f in self.root.rglob("*") if f.is_file())

    def open(self, file, mode="r", *args, **kwargs):
        fh = self.real(file, mode, *args, **kwargs)
        if isinstance(file, str | os.PathLike) and Path(file).is_relative_to(self.root) and set(mode) & set("wax+"):
            name = Path(file).name
            if self.fills_at is not None and name.startswith(CHECKPOINT + ".") and name.endswith(".tmp"):
                self.checkpoint_writes += 1
                if self.checkpoint_writes == self.fills_at:
                    self.capacity = self.used() + 64
            return _Limited(fh, self)
        return fh


class _Limited:
    def __init__(self, fh, disk: SmallDisk) -> None:
        self._fh, self._disk = fh, disk

    def write(self, data):
        self._fh.flush()
        n = len(data.encode() if isinstance(data, str) else bytes(data))
        room = self._disk.capacity - self._disk.used()
        if n > room:
            self._fh.write(data[:max(0, room)])
            self._fh.flush()
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self._fh.write(data)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._fh.close()

    def __getattr__(self, name):
        return getattr(self._fh, name)


def test_a_disk_that_fills_during_a_run_is_one_line_and_the_last_checkpoint_survives(tmp_path, capsys,
                                                                                     monkeypatch):
    ref = tmp_path / "ref"  # the same run, two updates, on a roomy disk: what the survivor must hold
    assert run_cli(train_args(ref, steps=128), capsys)[0] == 0
    run = tmp_path / "disk" / "run"
    run.parent.mkdir()
    disk = SmallDisk(run.parent, capacity=1 << 40, fills_at_checkpoint=3)  # full while update 3's is written
    monkeypatch.setattr(builtins, "open", disk.open)
    code, _, err = run_cli(train_args(run, steps=256), capsys)
    assert code == 2
    assert_one_line(err, f"no space left on device writing {run / CHECKPOINT}", "update 2", "--resume")
    assert not list(run.glob("*.tmp")), "the temporary checkpoint must go (it keeps the disk full)"
    kept, want = load_checkpoint(run)["engine"], load_checkpoint(ref)["engine"]
    assert kept["counters"]["update_idx"] == 2
    assert all(torch.equal(kept["policy"][k], want["policy"][k]) for k in want["policy"])
    monkeypatch.setattr(builtins, "open", disk.real)  # room again: the run continues
    code, _, err = run_cli(train_args(run, "--resume", steps=256), capsys)
    assert code == 0, err
    assert load_checkpoint(run)["engine"]["counters"]["update_idx"] == 4


@pytest.mark.parametrize("capacity", [10, 2000])  # full at config.json, at the first checkpoint
def test_a_disk_full_before_the_first_checkpoint_leaves_no_directory(tmp_path, capsys, monkeypatch, capacity):
    root = tmp_path / "disk"
    root.mkdir()
    monkeypatch.setattr(builtins, "open", SmallDisk(root, capacity).open)
    code, _, err = run_cli(train_args(root / "run"), capsys)
    assert code == 2
    assert_one_line(err, "no space left on device writing", str(root / "run"))
    assert not (root / "run").exists()


# ---------------------------------------------------------------- command lines


@pytest.mark.parametrize("args,needle", [
    (["train", "--task", "InvertedPendulum-v5", "--steps", "1.5", "--out", "x"], "invalid int value: '1.5'"),
    (["train", "--task", "InvertedPendulum-v5", "--env-kwargs", "{bad", "--out", "x"], "not valid JSON"),
    (["train", "--task", "InvertedPendulum-v5", "--policy-kwargs", "[1]", "--out", "x"], "expected a JSON object"),
    (["train", "--task", "InvertedPendulum-v5", "--no-such-flag", "--out", "x"], "unrecognized arguments"),
    (["train", "--task", "InvertedPendulum-v5"], "the following arguments are required: --out"),
    (["evaluate"], "the following arguments are required: run_dir"),
    (["nonsense"], "invalid choice: 'nonsense'"),
    ([], "the following arguments are required: COMMAND"),
])
def test_a_command_line_argparse_refuses_is_one_line_pointing_to_help(tmp_path, capsys, monkeypatch, args, needle):
    monkeypatch.chdir(tmp_path)
    code, out, err = run_cli(args, capsys)
    assert code == 2 and not out
    assert_one_line(err, needle, "--help`")
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("kwargs,needle", [
    ('{"alpha": "x"}', "alpha (the DR coefficient) must be a number >= 0, got 'x'"),
    ('{"beta": Infinity}', "beta (the UR coefficient) must be a number >= 0, got inf"),
    ('{"kl_max": null, "alpha": -1}', "alpha"),
    ('{"ur_mode": 3}', "ur_mode must be"),
])
def test_bad_method_kwargs_are_named_as_method_kwargs(tmp_path, capsys, kwargs, needle):
    out = tmp_path / "run"
    code, _, err = run_cli(train_args(out, "--method", "hat", "--method-kwargs", kwargs,
                                      task="hatrl/AntContinuousGoal-v0", steps=64), capsys)
    assert code == 2
    assert_one_line(err, "bad --method-kwargs", needle)
    assert "--policy-kwargs" not in err and not out.exists()


def _can_mount() -> bool:
    import shutil
    import subprocess

    return shutil.which("unshare") is not None and subprocess.run(
        ["unshare", "-rm", "true"], capture_output=True).returncode == 0


REAL_DISKS = """
set -u
H="{exe}"; A="--task InvertedPendulum-v5 --n-steps 64 --n-epochs 2 --minibatch-size 32 --checkpoint-every 1 --quiet \
--tensorboard false"
mount -t tmpfs -o size=1m tmpfs {ro}
$H train $A --steps 64 --out {ro}/run > /dev/null 2>&1 || exit 9
mount -o remount,ro {ro}
$H train $A --steps 64 --out {ro}/new 2> {log}/out.err; echo $? > {log}/out.rc
$H evaluate {ro}/run --episodes 1 2> {log}/eval.err; echo $? > {log}/eval.rc
mount -t tmpfs -o size=400k tmpfs {small}
$H train $A --steps 6400 --out {small}/run 2> {log}/full.err; echo $? > {log}/full.rc
ls {small}/run > {log}/full.ls
cp {small}/run/checkpoint.pt {log}/survivor.pt
"""


@pytest.mark.skipif(not _can_mount(), reason="needs `unshare -rm` (user and mount namespaces) to mount a tmpfs")
def test_real_read_only_and_full_tmpfs_mounts(tmp_path):
    """The same failures on real mounts (in a private mount namespace): a read-only tmpfs and a 400 KB one that
    holds one InvertedPendulum checkpoint but not a second beside it."""
    import subprocess
    import sys

    ro, small, log = tmp_path / "ro", tmp_path / "small", tmp_path / "log"
    for d in (ro, small, log):
        d.mkdir()
    script = REAL_DISKS.format(exe=Path(sys.executable).parent / "hatrl", ro=ro, small=small, log=log)
    res = subprocess.run(["unshare", "-rm", "bash", "-c", script], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    lines = {k: [ln for ln in (log / f"{k}.err").read_text().splitlines() if "settotalmass" not in ln and ln]
             for k in ("out", "eval", "full")}  # (MuJoCo's own deprecation warning, printed by C code)
    for k in lines:
        assert (log / f"{k}.rc").read_text().strip() == "2" and len(lines[k]) == 1, lines[k]
    assert lines["out"][0] == f"hatrl: error: read-only file system creating {ro / 'new'}"
    assert lines["eval"][0] == f"hatrl: error: read-only file system writing {ro / 'run' / 'eval.json'}"
    assert lines["full"][0].startswith(f"hatrl: error: no space left on device writing {small / 'run' / CHECKPOINT}")
    assert "the last good checkpoint (update" in lines["full"][0]
    assert not [n for n in (log / "full.ls").read_text().split() if n.endswith(".tmp")]
    assert load_checkpoint_file(log / "survivor.pt")["engine"]["counters"]["update_idx"] >= 1


def load_checkpoint_file(f: Path) -> dict:
    return torch.load(f, map_location="cpu", weights_only=False)


# ---------------------------------------------------------------- the hostile pass's inputs


@pytest.mark.parametrize("extra,needle", [
    (["--n-envs", "100000"], "--n-envs must lie in [1, 1024], got 100000"),
    (["--method", "hat", "--policy-kwargs", '{"critic_hidden": [100000000, 100000000]}'],
     "must be a list of integers from 1 to 16384"),
    (["--policy-kwargs", '{"hidden": [100000000]}'], "must be a list of integers from 1 to 16384"),
    (["--method", "hat", "--policy-kwargs", '{"critic_hidden": [1e8, 1e8]}'], "got [100000000.0, 100000000.0]"),
])
def test_absurd_sizes_are_one_line_before_anything_is_allocated(tmp_path, capsys, extra, needle):
    code, _, err = run_cli(train_args(tmp_path / "r", *extra, task="hatrl_test/DictCounter-v0", steps=64), capsys)
    assert code == 2
    assert_one_line(err, needle)
    assert not (tmp_path / "r").exists()


def test_networks_that_do_not_fit_in_memory_are_one_line(tmp_path, capsys, monkeypatch):
    """Sizes within bounds can still exceed a machine's memory: torch's allocator failure is one line too."""
    import hatrl.policies.gaussian

    def no_memory(*a, **k):
        raise RuntimeError("[enforce fail at alloc_cpu.cpp:127] DefaultCPUAllocator: can't allocate memory: you "
                           "tried to allocate 68719476736 bytes")

    monkeypatch.setattr(hatrl.policies.gaussian, "mlp", no_memory)
    code, _, err = run_cli(train_args(tmp_path / "r"), capsys)
    assert code == 2
    assert_one_line(err, "policy's networks do not fit in memory", "smaller layer sizes")
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("task,kwargs,default", [
    ("hatrl/AntContinuousGoal-v0", {"goal_radius": True}, "5.0"),
    ("Ant-v5", {"ctrl_cost_weight": False}, "0.5"),
])
def test_a_boolean_for_a_numeric_task_kwarg_is_refused(tmp_path, capsys, task, kwargs, default):
    code, _, err = run_cli(["train", "--task", task, "--steps", 64, "--n-steps", 64, "--n-envs", 1,
                            "--minibatch-size", 32, "--quiet", "--env-kwargs", json.dumps(kwargs),
                            "--out", tmp_path / "r"], capsys)
    assert code == 2
    key = next(iter(kwargs))
    assert_one_line(err, f"{key} takes a number, got {json.dumps(kwargs[key])}", f'{{"{key}": {default}}}')
    assert not (tmp_path / "r").exists()


def test_an_unknown_mujoco_gl_is_one_line_naming_the_fix(tmp_path):
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "hatrl.cli", *map(str, train_args(tmp_path / "r"))],
                          capture_output=True, text=True, env={**os.environ, "MUJOCO_GL": "nonsense"}, timeout=300)
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "MUJOCO_GL='nonsense' is not a renderer MuJoCo knows" in lines[0], proc.stderr
    assert "MUJOCO_GL=egl" in lines[0] and not (tmp_path / "r").exists()


def test_fps_zero_is_refused_not_replaced(tmp_path, capsys):
    code, _, err = run_cli(train_args(tmp_path / "r", steps=64), capsys)
    assert code == 0, err
    code, _, err = run_cli(["evaluate", tmp_path / "r", "--video", tmp_path / "v.gif", "--fps", 0], capsys)
    assert code == 2
    assert_one_line(err, "--fps 0: give a frame rate of 1 or more")
    assert not (tmp_path / "v.gif").exists() and not (tmp_path / "r" / "eval.json").exists()


def test_out_inside_another_run_directory_is_refused(tmp_path, capsys):
    run = tmp_path / "run"
    code, _, err = run_cli(train_args(run, steps=64), capsys)
    assert code == 0, err
    before = sorted(p.name for p in run.iterdir())
    for out in (run / "nested", run / "a" / "b"):
        code, _, err = run_cli(train_args(out, steps=64), capsys)
        assert code == 2
        assert_one_line(err, f"lies inside the run directory {run.resolve()}", "choose an --out outside it")
        code, _, err = run_cli(["transfer", "--from", run, "--method", "finetune", "--task", "InvertedPendulum-v5",
                                "--out", out, *TINY, "--steps", 64], capsys)
        assert code == 2 and "lies inside the run directory" in err, err
    assert sorted(p.name for p in run.iterdir()) == before
