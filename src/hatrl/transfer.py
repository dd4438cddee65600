"""Transfer set-up: what a run started from another run (``init_from``, ``hatrl transfer --from``) takes from it.

:func:`hatrl.train.train` calls these for every transfer, so the Python API and ``hatrl transfer`` do the same:

1. :func:`transfer_config`: the policy kwargs default to the source run's (the kept networks must be built
   exactly as there);
2. :func:`check_transfer_source`: the source run is one the method transfers from;
3. :func:`init_transfer`: the method's hooks (:class:`~hatrl.methods.registry.Method`) load the parameters it
   keeps (``transfer_init``) and choose the observation statistics it keeps (``transfer_obs_stats``).
"""

from __future__ import annotations

import dataclasses
import functools
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym

from hatrl.config import TrainConfig
from hatrl.errors import ConfigError
from hatrl.methods import get_method
from hatrl.runs import load_checkpoint, read_config

if TYPE_CHECKING:
    from hatrl.algos.ppo import PPO


def transfer_config(cfg: TrainConfig) -> TrainConfig:
    """``cfg`` with, for a transfer given no ``policy_kwargs``, the source run's: the networks a transfer keeps
    must be built exactly as in the source run. Given ``policy_kwargs`` are kept as they are (a transfer may
    build the parts it re-initializes otherwise). Not a transfer, or a source of a method this one does not
    transfer from (:func:`check_transfer_source` says so): ``cfg`` unchanged."""
    if cfg.init_from is None or cfg.policy_kwargs:
        return cfg
    src = read_config(Path(cfg.init_from))
    if src.method not in get_method(cfg.method, transfer=True).transfer_from:
        return cfg
    return dataclasses.replace(cfg, policy_kwargs=dict(src.policy_kwargs))


@dataclasses.dataclass(frozen=True)
class Robot:
    """What a policy's actions and state mean on a MuJoCo task: the model's joints (name, type) in order and the
    joint each actuator drives, in action order. The terrain, goals and obstacles of a task are not part of it."""

    joints: tuple[tuple[str, int], ...]
    actuated: tuple[str, ...]

    def describe(self) -> str:
        return f"actuated joints {', '.join(self.actuated)}"


@functools.lru_cache(maxsize=32)
def _robot_of(task: str, env_kwargs_json: str) -> Robot | None:
    import mujoco

    from hatrl.vec import env_factory

    if task not in gym.registry:  # a source task this hatrl no longer has: its sizes are still checked
        return None
    env = env_factory(task, json.loads(env_kwargs_json))()
    try:
        m = getattr(env.unwrapped, "model", None)
        if not isinstance(m, mujoco.MjModel):
            return None

        def joint(i: int) -> str:
            return mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, i) or f"joint {i}"

        joints = tuple((joint(i), int(m.jnt_type[i])) for i in range(m.njnt))
        driven = tuple(joint(int(m.actuator_trnid[i, 0])) if m.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT
                       else f"actuator {i}" for i in range(m.nu))
        return Robot(joints, driven)
    finally:
        env.close()


def robot(task: str, env_kwargs: dict[str, Any] | None = None) -> Robot | None:
    """The :class:`Robot` of ``task`` (built once, with ``env_kwargs``), or ``None`` for a task that is not a
    MuJoCo one (its spaces' sizes are all there is to compare)."""
    return _robot_of(task, json.dumps(env_kwargs or {}, sort_keys=True))


def check_same_robot(src: Path, src_task: str, src_kwargs: dict[str, Any], task: str, kwargs: dict[str, Any],
                     hint: str = "transfer from a run on the same robot") -> None:
    """Raise a :class:`ConfigError` (ending in ``hint``) unless ``task`` has the robot of the task of run
    ``src``, by model: equal sizes are not enough (HalfCheetah and Walker2d both take 6 actions and observe 17
    numbers)."""
    a, b = robot(src_task, src_kwargs), robot(task, kwargs)
    if a is not None and b is not None and a != b:
        raise ConfigError(f"{task} ({b.describe()}) is another robot than the one {src} was trained on "
                          f"({src_task}: {a.describe()}), whose joints its networks never drove; {hint}")


def check_transfer_source(cfg: TrainConfig) -> dict[str, Any]:
    """The source run's checkpoint, after checking that ``cfg.method`` can transfer from that run's method."""
    src = Path(cfg.init_from)
    src_cfg = read_config(src)
    method = get_method(cfg.method, transfer=True)
    if src_cfg.method not in method.transfer_from:
        raise ConfigError(f"--method {cfg.method!r} transfers from runs of {', '.join(method.transfer_from)}; "
                          f"{src} is a {src_cfg.method!r} run")
    return load_checkpoint(src)


def init_transfer(cfg: TrainConfig, engine: PPO) -> None:
    """Initialize a transfer run's policy and observation normalizer from the source run ``cfg.init_from``.

    The method decides which parameters it keeps (:attr:`Method.transfer_init`) and which statistics of a Dict
    observation's normalizer (:attr:`Method.transfer_obs_stats`: by default the ``state``'s, on which the kept
    networks were trained; the task information ``goal``, whose distribution is what the transfer changes,
    restarts); a Box-observation task keeps all. During the transfer a key's statistics stay fixed in every
    update that freezes a group reading it (:meth:`~hatrl.algos.ppo.PPO.frozen_obs_keys`): MCP's and MLSH's
    state statistics never move, HAT's state statistics never move and its goal statistics adapt in the gating
    phases. The reward scaler and Adam start fresh.
    """
    src = Path(cfg.init_from)
    ckpt = check_transfer_source(cfg)
    src_cfg = read_config(src)
    method = get_method(cfg.method, transfer=True)
    check_same_robot(src, src_cfg.task, src_cfg.env_kwargs, cfg.task, cfg.env_kwargs)
    s_obs, s_act = ckpt["observation_space"], ckpt["action_space"]
    t_obs, t_act = engine.envs.single_observation_space, engine.envs.single_action_space
    if s_act.shape != t_act.shape:
        raise ConfigError(f"cannot transfer from {src} ({src_cfg.task}, action size {s_act.shape}) to {cfg.task} "
                          f"(action size {t_act.shape}): the morphologies differ")
    s_state = s_obs["state"].shape if isinstance(s_obs, gym.spaces.Dict) else s_obs.shape
    t_state = t_obs["state"].shape if isinstance(t_obs, gym.spaces.Dict) else t_obs.shape
    if s_state != t_state:
        raise ConfigError(f"cannot transfer from {src} ({src_cfg.task}, state size {s_state}) to {cfg.task} "
                          f"(state size {t_state}): the primitives read the state, so it must match")
    for name in ("norm_obs", "norm_obs_keys"):  # the kept networks read the observation as the source's did
        mine, theirs = getattr(cfg.ppo, name), getattr(src_cfg.ppo, name)
        if mine != theirs:
            flag = name.replace("_", "-")
            value = str(theirs).lower() if isinstance(theirs, bool) else theirs
            raise ConfigError(f"--{flag} {mine!r} differs from the source run's ({theirs!r}, {src}): the kept "
                              f"networks were trained on observations normalized so; give --{flag} {value}")
    kwargs = method.resolve_kwargs(cfg.method_kwargs, transfer=True)
    try:
        method.transfer_init(engine.policy, ckpt["engine"]["policy"], kwargs)
        if method.transfer_start is not None:
            method.transfer_start(engine.policy, src, kwargs)
    except ValueError as e:
        raise ConfigError(f"cannot transfer from {src}: {e}") from e
    norm = ckpt["engine"]["obs_norm"]
    if engine.obs_norm.is_dict:
        keep_keys = method.transfer_obs_stats(kwargs, frozenset(engine.obs_norm.stats))
        keep = {k: v for k, v in norm.items() if k in keep_keys and k in engine.obs_norm.stats}
    else:
        keep = norm if "" in norm else {}
    try:
        engine.obs_norm.load_state_dict(keep)
    except (KeyError, ValueError) as e:
        raise ConfigError(f"cannot transfer the observation normalizer of {src}: {e}") from e
