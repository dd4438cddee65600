"""The MCP/HAT composite policy: k Gaussian primitives on the state, a gating network on (state, goal).

MCP, Peng et al. 2019 (https://arxiv.org/abs/1905.09808); HAT, Tseng et al., AAAI 2021. The action density is
the multiplicative composite ``pi(a|s,g) ∝ prod_i pi_i(a|s)^{w_i(s,g)}`` (:mod:`hatrl.distributions`), itself
a diagonal Gaussian, so log-prob and entropy are closed form.

Networks (every setting a field of :class:`~hatrl.policies.composite_config.CompositeConfig`, which a run's
``policy_kwargs`` build; the sizes from a preset, :data:`~hatrl.policies.composite_config.PRESETS`):

* **primitives** ``pi_i(a|s)``: a shared trunk and, per primitive, a branch ending in a mean and a log-std head.
  The k branches are one :class:`~hatrl.policies.networks.BatchedMLP` with a fused first layer (one GEMM/``bmm``
  per layer over all k), not a loop of k small networks: faster at PPO's minibatch size, where per-op dispatch
  dominates, and no slower at a rollout's (``benchmarks/results/batched_primitives.md``). Log-stds are state
  dependent, as in MCP, but where MCP's output layer is linear they are squashed by ``tanh`` into
  ``[log_std_min, log_std_max]``, so that a maximized KL cannot collapse them.
* **gating** ``w(s, g) in (0, 1)^k``: k sigmoid outputs (as MCP: not normalized; their sum sets the composite's
  sharpness), from separate state and goal encoders, concatenated, then the head; with no encoders, one MLP on
  the concatenated ``(s, g)``.
* **critic** ``V(s, g)``: an MLP on the concatenated state and goal, the same size as the flat baseline's
  (:class:`~hatrl.policies.gaussian.GaussianPolicy`) so the methods differ only in the actor.

Cost. The policy computes primitive-major (``[k, A, B]`` blocks; the ``[B, k, A]`` tensors it returns are
views), the layout :mod:`hatrl.distributions` reduces over ``k`` in, and the training loss's DR has a hand-
written backward (:mod:`hatrl.algos.regularizers`): per op, the step is dominated by dispatch, not arithmetic.
The engine's fast path (numpy inference, the loss's closed-form gradient) is :mod:`hatrl.kernels.composite`.

Parameter groups (the engine and the schedules select by these names): ``"primitives"``, ``"gating"``,
``"critic"``. On transfer, only ``"primitives"`` are loaded (:meth:`MCPPolicy.load_primitives`) and the gating is
re-initialized (:meth:`MCPPolicy.reset_gating`); the goal may change size between tasks, the state may not.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from hatrl.algos.regularizers import hat_regularizer_loss
from hatrl.distributions import composite_gaussian_log_w, normalized_entropy, softmax_entropy
from hatrl.policies.base import Obs, Policy, PolicyEval, PolicyStep
from hatrl.policies.composite_config import CompositeConfig
from hatrl.policies.networks import LOG_2PI, BatchedMLP, mlp


def _box_dim(space: gym.Space, what: str) -> int:
    if not isinstance(space, gym.spaces.Box):
        raise TypeError(f"MCPPolicy needs a Box {what}, got {space}")
    return int(np.prod(space.shape))


class MCPPolicy(Policy):
    """Multiplicative compositional policy (MCP) with HAT's regularizers; see the module docstring.

    Args:
        observation_space: ``Dict`` with Box entries ``config.state_key`` and ``config.goal_key``; a plain Box (or
            a Dict without the goal) is taken as the state alone, and the gating then reads the state only.
        action_space: Box with ``A`` dims.
        config: every other setting (default: ``CompositeConfig()``); a run builds it from its ``policy_kwargs``,
            ``CompositeConfig(**policy_kwargs)``.

    The settings are kept as plain attributes too (``alpha``, ``n_primitives``, ...; :attr:`config` is what the
    policy was built with): HAT's ``alpha``, ``beta``, ``kl_max`` and ``ur_mode`` are what
    :meth:`auxiliary_loss` reads, and a schedule may change them between phases.
    """

    def __init__(self, observation_space: gym.Space, action_space: gym.spaces.Box,
                 config: CompositeConfig | None = None) -> None:
        super().__init__()
        c = self.config = CompositeConfig() if config is None else config
        self.sizes = sizes = c.sizes  # the resolved network sizes
        self.state_key, self.goal_key = c.state_key, c.goal_key
        if isinstance(observation_space, gym.spaces.Dict):
            if c.state_key not in observation_space.spaces:
                raise TypeError(f"MCPPolicy's Dict observation needs a {c.state_key!r} entry, got "
                                f"{list(observation_space.spaces)}")
            self.state_dim = _box_dim(observation_space[c.state_key], f"observation[{c.state_key!r}]")
            has_goal = c.goal_key in observation_space.spaces
            self.goal_dim = _box_dim(observation_space[c.goal_key], f"observation[{c.goal_key!r}]") if has_goal else 0
            self._dict_obs = True
        else:
            self.state_dim, self.goal_dim, self._dict_obs = _box_dim(observation_space, "observation"), 0, False
        self.action_dim = _box_dim(action_space, "action space")
        self.n_primitives = k = c.n_primitives
        self.log_std_min, self.log_std_max = float(c.log_std_min), float(c.log_std_max)
        # Saved with the checkpoint so a transfer can check that the primitives it loads mean the same thing.
        self.register_buffer("primitive_log_std_bounds", torch.tensor([self.log_std_min, self.log_std_max]))
        self.composite_log_std_max = c.composite_log_std_max
        self.activation_name = c.activation
        self.alpha, self.beta, self.kl_max, self.ur_mode = float(c.alpha), float(c.beta), c.kl_max, c.ur_mode
        self.state_dependent_std = c.state_dependent_std
        self.gating_init_gain = float(c.gating_init_gain)
        self.gating_init_weight = float(c.gating_init_weight)
        self.gating_normalized = c.gating_normalized

        trunk = mlp(self.state_dim, sizes["primitive_trunk"], None, c.activation)
        branch = BatchedMLP(k, trunk.out_dim, sizes["primitive_branch"],
                            (2 if c.state_dependent_std else 1) * self.action_dim, c.activation,
                            out_gain=c.mean_init_gain, fused_first_layer=True)
        self.primitives = nn.ModuleDict({"trunk": trunk, "branch": branch})
        if not c.state_dependent_std:  # one pre-tanh log-std per primitive and action dimension
            self.primitives["log_std"] = _PrimitiveLogStd(k, self.action_dim)
        # The log-std head's bias (or the state-independent log-std's pre-activation) starts where tanh-squashing
        # gives log_std_init.
        frac = (c.log_std_init - c.log_std_min) / (c.log_std_max - c.log_std_min)
        self._log_std_bias = math.atanh(2.0 * frac - 1.0)
        self._init_log_std_bias()

        gating = {"state": mlp(self.state_dim, sizes["gating_state_hidden"], None, c.activation)}
        head_in = gating["state"].out_dim
        if self.goal_dim:
            gating["goal"] = mlp(self.goal_dim, sizes["gating_goal_hidden"], None, c.activation)
            head_in += gating["goal"].out_dim
        # out_gain 0.01 (default): logits start near their bias, every w near gating_init_weight, every primitive
        # used alike; a larger gain starts the gates varying with (s, g) (see gating_init_gain).
        gating["head"] = mlp(head_in, sizes["gating_hidden"], k, c.activation, out_gain=self.gating_init_gain)
        self.gating = nn.ModuleDict(gating)
        self._log_gate_sum = math.log(k * self.gating_init_weight)
        self._init_gating_bias()

        self.critic = mlp(self.state_dim + self.goal_dim, c.critic_hidden, 1, c.critic_activation, out_gain=1.0)
        self._gating_reads_concat = (bool(self.goal_dim) and not sizes["gating_state_hidden"]
                                     and not sizes["gating_goal_hidden"])
        self._log_prob_const = 0.5 * LOG_2PI * self.action_dim  # -log p(a) = sum(z^2/2 + log_std) + this
        self._entropy_const = 0.5 * (1.0 + LOG_2PI) * self.action_dim  # entropy = sum(log_std) + this

    # ---- the networks ----

    def _init_gating_bias(self) -> None:
        """The gating head's output bias at ``logit(gating_init_weight)`` (0 for the default 1/2), so that every
        gate starts at ``gating_init_weight``; with ``gating_init_weights``, gate i at its own."""
        w0 = self.config.gating_init_weights
        self.start_gates_at([self.gating_init_weight] * self.n_primitives if w0 is None else w0)

    def start_gates_at(self, weights: list[float] | tuple[float, ...]) -> None:
        """Set the gating head's output bias at ``logit(weights)``: gate i starts near ``weights[i]`` (exactly, at
        the default small ``gating_init_gain``), every other gating parameter as it is. A transfer's fresh gating
        started at the source gating's average blend (HAT's and MCP's ``gating_start="source-blend"``)."""
        if len(weights) != self.n_primitives or not all(0.0 < float(x) < 1.0 for x in weights):
            raise ValueError(f"the gates' start needs {self.n_primitives} weights in (0, 1), got {list(weights)}")
        with torch.no_grad():
            bias = self.gating["head"].layers[-1].bias
            w = torch.tensor([float(x) for x in weights], dtype=torch.float64)
            bias.copy_(torch.log(w / (1.0 - w)).to(bias.dtype))

    def _init_log_std_bias(self) -> None:
        with torch.no_grad():
            if self.state_dependent_std:
                self.primitives["branch"].biases[-1][..., self.action_dim:] = self._log_std_bias
            else:
                self.primitives["log_std"].pre.fill_(self._log_std_bias)

    def _split(self, obs: Obs) -> tuple[Tensor, Tensor | None]:
        """``(state [B, S], goal [B, G] or None)``."""
        if self._dict_obs != isinstance(obs, dict):
            raise TypeError(f"MCPPolicy was built for a {'Dict' if self._dict_obs else 'Box'} observation "
                            f"space, got a {type(obs).__name__}")
        if isinstance(obs, dict):
            s = obs[self.state_key].flatten(1)
            return s, (obs[self.goal_key].flatten(1) if self.goal_dim else None)
        return obs.flatten(1), None

    def primitive_params(self, s: Tensor) -> tuple[Tensor, Tensor]:
        """Every primitive's ``(mean, log_std)``, each ``[B, k, A]``, from states ``s [B, S]``."""
        # [k, 2A, B] (BatchedMLP.forward_feature_major); the [B, k, A] results are views of [k, A, B] blocks,
        # the primitive-major layout hatrl.distributions computes in.
        # (.forward: these run once per env step, where Module.__call__ overhead is a few % of the step)
        out = self.primitives["branch"].forward_feature_major(self.primitives["trunk"].forward(s))
        a = self.action_dim
        # tanh keeps log-std in the open interval (min, max) with a nonzero gradient everywhere.
        half = 0.5 * (self.log_std_max - self.log_std_min)
        if self.state_dependent_std:
            log_std = torch.tanh(out[:, a:]) * half + (self.log_std_min + half)
        else:  # [k, A, 1] broadcast over the batch: the same [k, A, B] layout
            log_std = (torch.tanh(self.primitives["log_std"].pre) * half + (self.log_std_min + half)).expand(
                -1, -1, out.shape[-1])
        return out[:, :a].permute(2, 0, 1), log_std.permute(2, 0, 1)

    def gating_logits(self, s: Tensor, g: Tensor | None, sg: Tensor | None = None) -> Tensor:
        """Gating pre-activations ``[B, k]`` (the head's output); ``w = sigmoid(logits)``. ``sg``: ``cat([s, g])``
        if already made."""
        if g is None:
            return self.gating["head"].forward(self.gating["state"].forward(s))
        if self._gating_reads_concat:  # no encoders: the head reads (s, g) itself
            return self.gating["head"].forward(torch.cat([s, g], dim=-1) if sg is None else sg)
        return self.gating["head"].forward(
            torch.cat([self.gating["state"].forward(s), self.gating["goal"].forward(g)], dim=-1))

    def _forward(self, obs: Obs) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
        """``(mean [B, A], log_std [B, A], w [B, k], mu [B, k, A], prim_log_std [B, k, A], value [B])``."""
        s, g = self._split(obs)
        sg = s if g is None else torch.cat([s, g], dim=-1)  # the critic's input (the gating head's, if no encoders)
        mu, prim_log_std = self.primitive_params(s)
        # logsigmoid is exact where sigmoid underflows to 0, so the composite never sees log(0).
        log_w = F.logsigmoid(self.gating_logits(s, g, sg))
        mean, log_std = composite_gaussian_log_w(mu, prim_log_std, self.composite_log_weights(log_w),
                                                 self.composite_log_std_max)
        return mean, log_std, log_w.exp(), mu, prim_log_std, self.critic.forward(sg).squeeze(-1)

    def composite_log_weights(self, log_w: Tensor) -> Tensor:
        """The log-weights ``[B, k]`` the composite reads: the gates' own, or rescaled to the fixed sum
        ``k * gating_init_weight`` with ``gating_normalized``."""
        if not self.gating_normalized:
            return log_w
        return log_w - torch.logsumexp(log_w, dim=-1, keepdim=True) + self._log_gate_sum

    # ---- the Policy interface ----

    def act(self, obs: Obs, state: dict[str, Tensor], deterministic: bool = False) -> PolicyStep:
        mean, log_std, w, _, _, value = self._forward(obs)
        # The log-prob of a ~ N(mean, std) from its own noise: a = mean + std * eps gives
        # log p(a) = -sum(eps^2 / 2 + log_std) - A/2 log(2 pi), with no (a - mean) / std to recompute.
        if deterministic:
            return PolicyStep(mean, torch.sub(-self._log_prob_const, log_std.sum(-1)), value, extras={"weights": w})
        eps = torch.randn_like(mean)
        actions = torch.addcmul(mean, eps, log_std.exp())
        log_prob = torch.sub(-self._log_prob_const, torch.addcmul(log_std, eps, eps, value=0.5).sum(-1))
        return PolicyStep(actions, log_prob, value, extras={"weights": w})

    def evaluate(self, obs: Obs, actions: Tensor, extras: dict[str, Tensor]) -> PolicyEval:
        """Extras out: ``weights [B, k]``, ``prim_mean [B, k, A]``, ``prim_log_std [B, k, A]`` (with gradients)."""
        mean, log_std, w, mu, prim_log_std, value = self._forward(obs)
        z = (actions - mean) * torch.exp(-log_std)
        log_prob = torch.sub(-self._log_prob_const, torch.addcmul(log_std, z, z, value=0.5).sum(-1))
        entropy = log_std.sum(-1) + self._entropy_const
        return PolicyEval(log_prob, entropy, value,
                          extras={"weights": w, "prim_mean": mu, "prim_log_std": prim_log_std})

    def value(self, obs: Obs, state: dict[str, Tensor]) -> Tensor:
        s, g = self._split(obs)
        sg = s if g is None else torch.cat([s, g], dim=-1)
        return self.critic(sg).squeeze(-1)

    def parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        return {"primitives": list(self.primitives.parameters()), "gating": list(self.gating.parameters()),
                "critic": list(self.critic.parameters())}

    def group_inputs(self) -> dict[str, tuple[str, ...] | None]:
        """The primitives read only the state (of a Dict observation); the gating and the critic read all."""
        return {"primitives": (self.state_key,) if self._dict_obs else None, "gating": None, "critic": None}

    def auxiliary_loss(self, obs: Obs, ev: PolicyEval) -> tuple[Tensor, dict[str, Tensor]]:
        """HAT's ``-alpha * DR_bounded - beta * UR`` from :meth:`evaluate`'s extras, and detached metrics.

        With ``alpha = beta = 0`` the loss is a constant 0 and the metrics (``hat/pairwise_kl``, ``hat/dr``,
        ``hat/ur``, ...) are still reported. Also ``hat/log_std_min``, ``hat/log_std_max`` (the primitives'
        extreme log-stds in the minibatch; bounds ``[log_std_min, log_std_max]``) and ``hat/mean_abs_max`` (their
        largest ``|mean|``): where a runaway DR would show first (the engine averages them over minibatches).
        """
        missing = {"weights", "prim_mean", "prim_log_std"} - set(ev.extras)
        if missing:
            raise KeyError(f"auxiliary_loss needs MCPPolicy.evaluate's extras; missing {sorted(missing)}")
        mu, log_std = ev.extras["prim_mean"], ev.extras["prim_log_std"]
        loss, metrics = hat_regularizer_loss(mu, log_std, ev.extras["weights"], alpha=self.alpha, beta=self.beta,
                                             kl_max=self.kl_max, ur_mode=self.ur_mode)
        with torch.no_grad():  # what a runaway DR would show first: stds at a bound, means leaving the box
            metrics["hat/log_std_min"] = log_std.min()
            metrics["hat/log_std_max"] = log_std.max()
            metrics["hat/mean_abs_max"] = mu.abs().max()
        return loss, metrics

    def rollout_diagnostics(self, extras: dict[str, Tensor]) -> dict[str, float]:
        """From ``weights [T, N, k]``: ``hat/weight_{i}`` (mean weight of primitive i: its utilization),
        ``hat/weight_entropy`` (mean entropy of ``softmax(w)``, the UR measure) and
        ``hat/weight_entropy_normalized`` (mean entropy of ``w / sum w``, in ``[0, log k]``, easier to read)."""
        w = extras["weights"].detach().reshape(-1, self.n_primitives).float()
        out = {f"hat/weight_{i}": float(m) for i, m in enumerate(w.mean(0).tolist())}
        out["hat/weight_entropy"] = float(softmax_entropy(w).mean())
        out["hat/weight_entropy_normalized"] = float(normalized_entropy(w).mean())
        return out

    # ---- transfer ----

    def reset_gating(self, generator_seed: int | None = None) -> None:
        """Re-initialize the gating network's parameters in place (HAT/MCP transfer re-initializes phi).

        The same scheme as at construction; ``generator_seed`` makes it reproducible without touching the global
        RNG (``None``: draw from the global RNG). Tensors are updated in place, so an optimizer built earlier
        still holds them, but its state for them (Adam moments) is stale: build or reset it afterwards.
        """
        device = next(self.gating.parameters()).device
        gen = None if generator_seed is None else torch.Generator(device=device).manual_seed(generator_seed)
        self.gating["state"].reset_parameters(gen)
        if "goal" in self.gating:
            self.gating["goal"].reset_parameters(gen)
        self.gating["head"].reset_parameters(gen)
        self._init_gating_bias()

    def reset_group(self, name: str) -> None:
        """Re-initialize group ``name`` in place (the engine's hook; it also drops the group's Adam state)."""
        if name == "gating":
            self.reset_gating()
        elif name == "primitives":
            self.primitives["trunk"].reset_parameters()
            self.primitives["branch"].reset_parameters()
            self._init_log_std_bias()
        elif name == "critic":
            self.critic.reset_parameters()
        else:
            raise ValueError(f"MCPPolicy has groups primitives, gating, critic; cannot reset {name!r}")

    def check_compatible(self, other: Policy) -> None:
        """Raise ValueError unless ``other``'s primitives can be loaded into this policy.

        Only the primitives transfer, so the state and action sizes, ``k``, the primitive architecture and
        log-std bounds must match; the goal (read only by the gating and critic) may differ.
        """
        if not isinstance(other, MCPPolicy):
            raise ValueError(f"the source policy is a {type(other).__name__}, not an MCPPolicy: transfer needs "
                             "primitives pretrained with --method hat or --method mcp")
        if other.activation_name != self.activation_name:
            raise ValueError(f"the source primitives use activation {other.activation_name!r}, this policy "
                             f"{self.activation_name!r}: build it with the source run's policy_kwargs")
        self._check_primitive_state(other.primitives.state_dict(), other.primitive_log_std_bounds)

    def _check_primitive_state(self, theirs: Mapping[str, Tensor], bounds: Tensor | None) -> None:
        """Compare a source's ``primitives`` state dict (keys without the ``primitives.`` prefix) with ours."""
        src_s, src_a, src_k = _primitive_dims(theirs)
        if src_s != self.state_dim:
            raise ValueError(f"the source run's state has {src_s} dims, this task's {self.state_dim}: "
                             "primitives read the state, so they cannot transfer between these tasks")
        if src_a != self.action_dim:
            raise ValueError(f"the source run's action has {src_a} dims, this task's {self.action_dim}: "
                             "the primitives cannot act in this task")
        if src_k != self.n_primitives:
            raise ValueError(f"the source run has {src_k} primitives, this policy {self.n_primitives}: "
                             "build it with the source run's n_primitives")
        for name, v in self.primitives.state_dict().items():
            if name not in theirs or theirs[name].shape != v.shape:
                shape = tuple(theirs[name].shape) if name in theirs else "missing"
                raise ValueError(f"primitive parameter {name} is {shape} in the source run, {tuple(v.shape)} "
                                 "here: build the policy with the source run's primitive_trunk, "
                                 "primitive_branch and state_dependent_std")
        if bounds is not None and not torch.equal(bounds.cpu(), self.primitive_log_std_bounds.cpu()):
            raise ValueError(f"the source primitives' log-std bounds are {bounds.tolist()}, this policy's "
                             f"{self.primitive_log_std_bounds.tolist()}: build it with the source run's "
                             "log_std_min and log_std_max")

    def load_primitives(self, source: MCPPolicy | Mapping[str, Tensor]) -> None:
        """Copy the primitives of ``source`` into this policy, in place, after checking they fit.

        ``source`` is an :class:`MCPPolicy` or a whole policy ``state_dict`` (e.g. a checkpoint's; only its
        ``primitives.*`` entries and ``primitive_log_std_bounds`` are read). Raises ValueError, saying why,
        when the state or action sizes, ``k`` or the primitive architecture differ.
        """
        if isinstance(source, MCPPolicy):
            self.check_compatible(source)
            theirs = source.primitives.state_dict()
        else:
            prefix = "primitives."
            theirs = {k[len(prefix):]: v for k, v in source.items() if k.startswith(prefix)}
            if not theirs:
                raise ValueError("the source run's parameters hold no MCP primitives ('primitives.*'): transfer "
                                 "needs a run trained with --method hat or --method mcp")
            self._check_primitive_state(theirs, source.get("primitive_log_std_bounds"))
        self.primitives.load_state_dict(theirs)


def _primitive_dims(sd: Mapping[str, Tensor]) -> tuple[int, int, int]:
    """``(state_dim, action_dim, k)`` of a primitives state dict (trunk first, then the batched branch)."""
    first = next(iter(sd.values()))
    branch = [k for k in sd if k.startswith("branch.biases.")]
    last_bias = sd[max(branch, key=lambda k: int(k.rsplit(".", 1)[1]))]  # [k, 1, 2A] ([k, 1, A]: log_std.pre)
    # A trunk Linear weight is [out, in]; with no trunk, the first tensor is the branch's [in, k, out].
    state_dim = first.shape[1] if first.dim() == 2 else first.shape[0]
    per_primitive = 1 if "log_std.pre" in sd else 2
    return int(state_dim), int(last_bias.shape[-1]) // per_primitive, int(last_bias.shape[0])


class _PrimitiveLogStd(nn.Module):
    """State-independent primitive log-stds: ``pre [k, A, 1]``, squashed by ``tanh`` into the bounds."""

    def __init__(self, k: int, action_dim: int) -> None:
        super().__init__()
        self.pre = nn.Parameter(torch.zeros(k, action_dim, 1))
