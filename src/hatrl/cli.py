"""The ``hatrl`` command: train, transfer, evaluate, pack, tasks, methods, demo.

Every user mistake ends in one line ``hatrl: error: ...`` on stderr and exit status 2 (no traceback), and so does
a file system that refuses a write (full, read-only: the line names the path); a training run that goes
non-finite exits with status 3 and keeps its last good checkpoint. :func:`main` is the one place that formats
them: the code below raises :class:`~hatrl.errors.HatrlError` (or lets an ``OSError`` through) and never prints
an error itself.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import types
import typing
from pathlib import Path
from typing import Any

from hatrl.config import PPOConfig, TrainConfig
from hatrl.errors import ConfigError, HatrlError, NonFiniteError, UsageError, os_error_message

# TrainConfig fields whose flag differs from the field name, and fields the CLI sets otherwise.
_RENAMES = {"total_steps": "steps"}
RESUME_HELP = ("continue the run in --out from its checkpoint (with the same options; a larger --steps extends it, "
               "a finished run too)")
_SKIP = {"ppo", "init_from"}


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are a :class:`UsageError` (one line, pointing to ``--help``) instead of the
    usage block and ``sys.exit``; :func:`main` prints it. Subcommand parsers are of this class too."""

    def error(self, message: str) -> typing.NoReturn:
        command = self.prog.removeprefix("hatrl").strip()
        raise UsageError(f"{command + ': ' if command else ''}{message} (see `{self.prog} --help`)")


def _flag(name: str) -> str:
    return "--" + _RENAMES.get(name, name).replace("_", "-")


def config_flags(values: dict[str, typing.Any]) -> list[str]:
    """``hatrl train`` flags that set ``values`` (TrainConfig or PPOConfig fields; None: the flag's default, left
    out), e.g. ``{"n_steps": 512, "norm_obs": True}`` -> ``["--n-steps", "512", "--norm-obs", "true"]``: for
    scripts that run the CLI with a config read from a run."""
    out: list[str] = []
    for k, v in values.items():
        if v is not None:
            out += [_flag(k), ("true" if v else "false") if isinstance(v, bool) else str(v)]
    return out


def _bool(s: str) -> bool:
    v = s.strip().lower()
    if v in ("1", "true", "yes", "on"):
        return True
    if v in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true/false, got {s!r}")


def _json_dict(s: str) -> dict:
    try:
        d = json.loads(s)
    except json.JSONDecodeError as e:
        raise argparse.ArgumentTypeError(f"not valid JSON ({e}): {s!r}") from e
    if not isinstance(d, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object like '{{\"key\": 1}}', got {s!r}")
    return d


def _arg_type(tp: Any) -> Any:
    if isinstance(tp, str):
        tp = eval(tp, vars(typing))  # annotations are strings under `from __future__ import annotations`
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        tp = next(a for a in typing.get_args(tp) if a is not type(None))
    return {bool: _bool, dict: _json_dict}.get(tp, tp)


def _add_dataclass_args(parser: argparse.ArgumentParser, cls: type, skip: set[str] = frozenset(),
                        title: str | None = None) -> None:
    group = parser.add_argument_group(title) if title else parser
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        group.add_argument(_flag(f.name), dest=f.name, type=_arg_type(f.type), default=None,
                           metavar=f.name.upper() if f.type not in ("bool", bool) else "BOOL",
                           help=f"{f.metadata.get('help', '')} (default: {default})")


_MERGED = ("policy_kwargs", "method_kwargs", "env_kwargs")
"""Dict fields where the keys given on the command line go over the preset's (or the resumed run's) keys."""


def _train_config(args: argparse.Namespace, source: Path | None = None) -> TrainConfig:
    """The run's config: the values given on the command line over a base. The base of a new run is its preset
    (:mod:`hatrl.presets`: ``--preset``, else the task's default), and for a transfer the source run's PPO with
    the preset's transfer settings over it; the base of ``--resume`` is the run's own saved config, so a run
    resumes with the values it was made with whatever the presets say today."""
    from hatrl import presets
    from hatrl.runs import CONFIG, never_started, read_config

    ppo = {f.name: getattr(args, f.name) for f in dataclasses.fields(PPOConfig)
           if getattr(args, f.name, None) is not None}
    top = {f.name: getattr(args, f.name) for f in dataclasses.fields(TrainConfig)
           if f.name not in _SKIP and getattr(args, f.name, None) is not None}
    if source is not None:
        top["init_from"] = str(source)
    out = Path(args.out)
    if args.resume and (out / CONFIG).exists() and not never_started(out):
        saved = read_config(out).to_dict()
        base_ppo, base = saved.pop("ppo"), saved
        base.pop("init_from", None)
    else:
        name = presets.canonical(top.get("preset") or presets.default_preset(top["task"]))  # the version run
        method = top.get("method", TrainConfig.method)
        src = read_config(source) if source is not None and not args.preset else None
        if src is not None and name in presets.STANDARD_VERSIONS:  # the transfer settings of its source's version
            name = presets.standard_version_of(src.task, src.method, src.n_envs, src.ppo.__dict__) or name
        p = presets.resolve(name, top["task"], method, transfer=source is not None)
        if src is not None:  # a transfer trains as its source did, unless told otherwise
            # its PPO and its envs: an update of the source's n_steps x n_envs steps
            base_ppo, n_envs = {**src.ppo.__dict__, **p["transfer_ppo"]}, src.n_envs
        else:
            base_ppo, n_envs = {**p["ppo"], **p["transfer_ppo"]}, p["n_envs"]
        base = {"preset": name, "n_envs": n_envs, **{k: p[k] for k in _MERGED}}
    for k in _MERGED:
        if k in base and k in top:
            top[k] = {**base[k], **top[k]}
    return TrainConfig(**{**base, **top}, ppo=PPOConfig(**{**base_ppo, **ppo}))


def _announce(cfg: TrainConfig, source: Path | None) -> None:
    """The run's first line: the preset and the values it runs that differ from the engine's defaults
    (``source``: the run whose PPO a transfer took)."""
    d = PPOConfig()
    ppo = ", ".join(f"{k} {v}" for k, v in cfg.ppo.__dict__.items() if getattr(d, k) != v) or "the engine's"
    where = f"preset {cfg.preset}" + (f", PPO from {source}" if source is not None else "")
    pk = json.dumps(cfg.policy_kwargs) if cfg.policy_kwargs else ("the source's" if source else "the defaults")
    envs = f"; {cfg.n_envs} envs" if cfg.n_envs != 1 else ""
    print(f"{cfg.method} on {cfg.task} ({where}): PPO {ppo}{envs}; policy {pk}"
          + (f"; method {json.dumps(cfg.method_kwargs)}" if cfg.method_kwargs else "")
          + (f"; task {json.dumps(cfg.env_kwargs)}" if cfg.env_kwargs else ""), flush=True)


def _cmd_train(args: argparse.Namespace) -> int:
    from hatrl.train import train
    from hatrl.vec import check_task

    if not args.task:
        raise ConfigError("--task is required, e.g. --task HalfCheetah-v5 (see `hatrl tasks`)")
    check_task(args.task)
    cfg = _train_config(args)
    _announce(cfg, None)
    out = train(cfg, args.out, resume=args.resume, progress=not args.quiet)
    print(f"run directory: {out}")
    return 0


def _cmd_transfer(args: argparse.Namespace) -> int:
    from hatrl.train import train
    from hatrl.vec import check_task

    if not args.task:
        raise ConfigError("--task is required: the target task, e.g. --task hatrl/TransAntContinuousGoal-v0")
    check_task(args.task)
    if args.method is None:
        raise ConfigError("--method is required for transfer (e.g. hat, mcp, finetune; see `hatrl methods`)")
    if not Path(args.source, "config.json").exists():
        raise ConfigError(f"--from {args.source} is not a hatrl run directory (no config.json)")
    mk = dict(args.method_kwargs or {})
    if args.period is not None:
        if "period" in mk and mk["period"] != args.period:
            raise ConfigError("--period and --method-kwargs '{\"period\": ...}' disagree; give one")
        mk["period"] = args.period
    args.method_kwargs = mk
    cfg = _train_config(args, source=Path(args.source))  # train() takes the source's policy kwargs
    _announce(cfg, None if args.preset or args.resume else Path(args.source))
    out = train(cfg, args.out, resume=args.resume, progress=not args.quiet)
    print(f"run directory: {out}")
    return 0


VIDEO_DEFAULTS = {"video_episodes": 1, "video_steps": None, "video_first_episode": 1, "fps": None,
                  "video_size": "480x360", "shadows": False}
"""``hatrl evaluate``'s video options (by their argparse names) and defaults: set without ``--video``, refused."""


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from hatrl.evaluation import evaluate

    if args.video:
        from hatrl.video import FORMATS, check_writer_installed

        if Path(args.video).suffix not in FORMATS:  # before the episodes run, not after
            raise ConfigError(f"--video {args.video}: name the file .mp4 or .gif")
        check_writer_installed()
        if args.video_first_episode < 1:
            raise ConfigError(f"--video-first-episode {args.video_first_episode}: episodes count from 1")
        if args.fps is not None and args.fps < 1:
            raise ConfigError(f"--fps {args.fps}: give a frame rate of 1 or more (default: real time)")
    else:
        given = ["--" + k.replace("_", "-") for k, default in VIDEO_DEFAULTS.items() if getattr(args, k) != default]
        if given:
            raise ConfigError(f"{', '.join(given)} set the video: add --video PATH")
    if args.env_kwargs is not None and args.task is None:
        raise ConfigError("--env-kwargs needs --task (the run's own task keeps its own keywords)")
    env_kwargs = args.env_kwargs
    res = evaluate(args.run_dir, episodes=args.episodes, seed=args.seed, deterministic=not args.stochastic,
                   task=args.task, env_kwargs=env_kwargs, out=args.out)
    from hatrl.evaluation import eval_destination
    from hatrl.runs import eval_file

    dest = eval_destination(args.run_dir, args.out)
    wrote = (f"wrote {dest / eval_file(args.task)}" if dest is not None else
             f"wrote nothing into the packed run {args.run_dir} (--out DIR keeps the evaluation)")
    print(f"{res['task']} ({res['method']}, {res['env_steps_trained']} env steps): return "
          f"{res['return_mean']:.2f} ± {res['return_std']:.2f} over {res['episodes']} episodes "
          f"(mean length {res['length_mean']:.0f}); {wrote}")
    for title, d in (("reward terms per episode", res["reward_terms_mean"]),
                     ("at episode end", res["info_at_end_mean"])):
        if d:
            print(f"  {title}: " + ", ".join(f"{k} {v:.4g}" for k, v in d.items()))
    if args.video:  # after eval.json is written: a renderer failure loses nothing of the evaluation
        from hatrl.video import record_video

        width, height = _size(args.video_size)
        v = record_video(args.run_dir, args.video, episodes=args.video_episodes, max_steps=args.video_steps,
                         fps=args.fps, width=width, height=height, seed=args.seed,
                         deterministic=not args.stochastic, shadows=args.shadows,
                         first_episode=args.video_first_episode - 1)
        print(f"wrote {v['path']}: {v['frames']} frames, {v['width']}x{v['height']} at {v['fps']} fps")
    return 0


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--video-size {text!r}: give WIDTHxHEIGHT in pixels, e.g. 480x360") from None
    return w, h


def _cmd_tasks(args: argparse.Namespace) -> int:
    if args.snapshot:  # before anything imports MuJoCo's rendering: headless GL
        import os

        os.environ.setdefault("MUJOCO_GL", "egl")
    import gymnasium as gym

    import hatrl  # noqa: F401
    from hatrl.envs import catalog

    try:
        catalog.select(args.names)
    except KeyError as e:
        raise ConfigError(e.args[0]) from None
    if args.snapshot:
        if min(args.width, args.height) <= 0:
            raise ConfigError(f"--width and --height must be positive pixels, got {args.width}x{args.height}")
        for path in catalog.snapshot_all(args.snapshot, args.names, width=args.width, height=args.height):
            print(f"wrote {path}")
        return 0
    print(catalog.format_listing(catalog.catalog(args.names)))
    if args.all:
        print("\nother Gymnasium ids (any with a Box action space works too):")
        print("\n".join(sorted(k for k in gym.registry if not k.startswith("hatrl/"))))
    return 0


def _cmd_presets(args: argparse.Namespace) -> int:
    from hatrl.presets import PRESETS_FILE, canonical, presets

    for name, p in presets().items():
        print(f"{name}: {p.pop('description', '')}")
        for key, value in p.items():
            print(f"    {key}: {json.dumps(value)}")
    print(f"(defaults: standard, now {canonical('standard')}, for the hatrl tasks, sb3-defaults for other ids; the "
          f"data: {PRESETS_FILE})")
    return 0


def _cmd_methods(args: argparse.Namespace) -> int:
    from hatrl.methods import METHODS

    for m in METHODS.values():
        print(f"{m.name:14s} {m.summary}")
        if m.from_scratch:
            kw = ", ".join(f"{k}={v!r}" for k, v in m.method_kwargs.items()) or "-"
            print(f"{'':14s} hatrl train --method-kwargs: {kw}")
        if m.transfer_init is not None:
            kw = ", ".join(f"{k}={v!r}" for k, v in m.transfer_kwargs.items()) or "-"
            print(f"{'':14s} hatrl transfer --method-kwargs: {kw} (from runs of: {', '.join(m.transfer_from)})")
    return 0


def _cmd_pack(args: argparse.Namespace) -> int:
    from hatrl.pack import PACKED, pack_run

    info = pack_run(args.run_dir, args.dest)
    before, after = sum(info["source_bytes"].values()), sum(info["bytes"].values())
    state = "finished" if info["finished"] else f"unfinished: {info['updates']}/{info['updates_planned']} updates"
    print(f"packed {args.run_dir} ({info['method']} on {info['task']}, {info['env_steps']:,} env steps, {state}) "
          f"into {args.dest}: {after / 1e6:.1f} MB (from {before / 1e6:.1f} MB); {Path(args.dest) / PACKED} says so")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from hatrl.demo import run_demo

    return run_demo(Path(args.out), steps=args.steps, quiet=args.quiet, full=args.full, clips=not args.no_clips)


def make_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="hatrl", description="Long-range policy transfer with hierarchical "
                                "primitives (HAT, Tseng et al., AAAI 2021) on MuJoCo.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    t = sub.add_parser("train", help="train a policy on a task", description="Train a policy with PPO.")
    t.add_argument("--out", required=True, help="run directory to create (or continue, with --resume)")
    t.add_argument("--resume", action="store_true", help=RESUME_HELP)
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_dataclass_args(t, TrainConfig, skip=_SKIP, title="run")
    _add_dataclass_args(t, PPOConfig, title="PPO")
    t.set_defaults(func=_cmd_train)

    tr = sub.add_parser("transfer", help="transfer a pretrained run to a new task",
                        description="Initialize a policy from a pretrained run (--from) and train it on --task "
                        "with the method's transfer schedule (hat: alternate gating / primitives every --period "
                        "updates; mcp: primitives frozen; finetune: everything trains).")
    tr.add_argument("--from", dest="source", required=True, help="the pretrained run directory")
    tr.add_argument("--out", required=True, help="run directory to create (or continue, with --resume)")
    tr.add_argument("--period", type=int, default=None,
                    help="hat: PPO updates per phase of the alternation (shortcut for --method-kwargs period)")
    tr.add_argument("--resume", action="store_true", help=RESUME_HELP)
    tr.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_dataclass_args(tr, TrainConfig, skip=_SKIP, title="run")
    _add_dataclass_args(tr, PPOConfig, title="PPO")
    tr.set_defaults(func=_cmd_transfer)

    e = sub.add_parser("evaluate", help="evaluate a run's policy", description="Run the deterministic policy "
                       "(mean action) of a run for some episodes; write RUN_DIR/eval.json (--out DIR: DIR/eval.json; "
                       "a packed run's directory is not written into).")
    e.add_argument("run_dir", help="a run directory written by `hatrl train`")
    e.add_argument("--episodes", type=int, default=10, help="episodes to run (default: 10)")
    e.add_argument("--seed", type=int, default=0, help="seed of the evaluation envs (default: 0)")
    e.add_argument("--stochastic", action="store_true", help="sample actions instead of the mean")
    e.add_argument("--task", default=None, help="evaluate on this task instead of the run's (same robot and "
                   "observations, e.g. a pretraining on its transfer task); writes eval-<Name>.json")
    e.add_argument("--env-kwargs", type=_json_dict, default=None, help="JSON keywords of --task (default: none)")
    e.add_argument("--out", metavar="DIR", default=None, help="write eval.json and eval_history.jsonl into DIR "
                   "(default: the run directory; a packed run, committed or shared, is left as it is)")
    v = e.add_argument_group("video (rendered headless: MUJOCO_GL=egl if unset)")
    v.add_argument("--video", metavar="PATH", default=None,
                   help="also render the policy's episodes (the same seeds) into PATH: .mp4 or .gif")
    v.add_argument("--video-episodes", type=int, help="episodes in the video (default: 1)")
    v.add_argument("--video-steps", type=int, help="cut each episode after this many steps")
    v.add_argument("--video-first-episode", type=int, metavar="K",
                   help="start the video at the K-th episode of the evaluation (the ones before run whole, "
                        "unrendered; default: 1)")
    v.add_argument("--fps", type=int, help="frame rate (default: real time, at most 50 for GIF)")
    v.add_argument("--video-size", help="WIDTHxHEIGHT in pixels (default: 480x360)")
    v.add_argument("--shadows", action="store_true", help="render shadows and reflections (~6x slower)")
    e.set_defaults(func=_cmd_evaluate, **VIDEO_DEFAULTS)

    ta = sub.add_parser("tasks", help="list the registered tasks", description="List the hatrl tasks (spaces, "
                        "keywords), or with --snapshot write one PNG per task (MUJOCO_GL=egl if unset).")
    ta.add_argument("names", nargs="*", help="task names or ids (default: every hatrl task)")
    ta.add_argument("--all", action="store_true", help="also list every other Gymnasium id")
    ta.add_argument("--snapshot", metavar="DIR", default=None, help="write DIR/<Name>.png per task instead")
    ta.add_argument("--width", type=int, default=480, help="snapshot width in pixels (default: 480)")
    ta.add_argument("--height", type=int, default=320, help="snapshot height in pixels (default: 320)")
    ta.set_defaults(func=_cmd_tasks)

    pk = sub.add_parser("pack", help="copy a run small enough to commit and share (transfer and evaluate from it)",
                        description="Copy run directory RUN to the new directory DEST with a checkpoint of only "
                        "the policy, the observation statistics and the counters (no optimizer or env state: "
                        "about a quarter of the size), progress.csv at 6 significant digits, and the "
                        "evaluations. A packed run transfers (`hatrl transfer --from DEST`), evaluates and "
                        "renders like the original, but cannot be resumed.")
    pk.add_argument("run_dir", metavar="RUN", help="a run directory written by `hatrl train` or `hatrl transfer`")
    pk.add_argument("dest", metavar="DEST", help="the packed copy's directory (must not exist)")
    pk.set_defaults(func=_cmd_pack)

    m = sub.add_parser("methods", help="list the training methods")
    m.set_defaults(func=_cmd_methods)
    ps = sub.add_parser("presets", help="list the settings presets (--preset) and their values")
    ps.set_defaults(func=_cmd_presets)

    d = sub.add_parser("demo", help="skill transfer on the ant pair from the committed pretrainings (`make demo`)",
                       description="Transfer HAT (also keeping its source gating) and MCP from the committed "
                       "pretrainings (pretrained/ant/) to TransAntContinuousGoal beside Scratch, 2 seeds, and "
                       "write the report with its claims, goals reached and clips (~15 minutes on 2 cores).")
    d.add_argument("--out", default="demo", help="directory for the demo's runs and figures (default: demo)")
    d.add_argument("--steps", type=int, default=None, help="transfer env steps of every run (default: 100000)")
    d.add_argument("--full", action="store_true", help="pretrain HAT and MCP too (2M steps each, ~1 h more on "
                   "2 cores) instead of copying the committed pretrainings")
    d.add_argument("--no-clips", action="store_true", help="write the report without rendering clips")
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    d.set_defaults(func=_cmd_demo)
    from hatrl.experiments.cli import add_parsers
    add_parsers(sub)
    return p


def _check_mujoco_gl() -> None:
    """A ``MUJOCO_GL`` that MuJoCo refuses makes ``import mujoco`` itself raise, wherever it first happens (a
    traceback from inside Gymnasium): one clear line instead, before anything runs."""
    import os

    if "MUJOCO_GL" not in os.environ:
        return
    try:
        import mujoco  # noqa: F401
    except RuntimeError as e:
        if "MUJOCO_GL" not in str(e):
            raise
        raise ConfigError(f"MUJOCO_GL={os.environ['MUJOCO_GL']!r} is not a renderer MuJoCo knows; unset it, or set "
                          "MUJOCO_GL=egl (headless), glfw (with a display) or osmesa") from None


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


INTERRUPT_HINTS = {
    "train": "continue with the same command and --resume",
    "transfer": "continue with the same command and --resume",
    "experiment": "rerun the same command to continue (finished jobs are kept)",
    "demo": "rerun the same command to continue (finished jobs are kept)",
    "report": "rerun the same command (the clips rendered so far are kept)",
}
"""What ``hatrl`` says after Ctrl-C, by command: how to go on without losing what was done (the other commands
keep nothing and are simply run again)."""


def main(argv: list[str] | None = None) -> int:
    """Run the ``hatrl`` command; returns the exit status. Every error is formatted here, as one line."""
    args = None
    try:
        args = make_parser().parse_args(argv)
        if getattr(args, "video", None) or getattr(args, "snapshot", None) or getattr(args, "clips", False):
            import os

            os.environ.setdefault("MUJOCO_GL", "egl")  # headless GL, read when MuJoCo is first imported
        _check_mujoco_gl()
        return int(args.func(args) or 0)
    except NonFiniteError as e:
        print(f"hatrl: error: {_one_line(e)}", file=sys.stderr)
        return 3
    except HatrlError as e:
        print(f"hatrl: error: {_one_line(e)}", file=sys.stderr)
        return 2
    except MemoryError:
        print("hatrl: error: out of memory; lower --n-envs, --n-steps or the network sizes of --policy-kwargs",
              file=sys.stderr)
        return 2
    except OSError as e:  # the file system refused (what hatrl writes itself raises a StorageError naming it)
        print(f"hatrl: error: {_one_line(os_error_message(e, 'at'))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        hint = INTERRUPT_HINTS.get(getattr(args, "command", None), "")
        print(f"hatrl: interrupted{'; ' + hint if hint else ''}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
