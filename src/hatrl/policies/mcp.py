"""The MCP/HAT composite policy: k Gaussian primitives on the state, a gating network on (state, goal).

MCP, Peng et al. 2019 (https://arxiv.org/abs/1905.09808); HAT, Tseng et al., AAAI 2021. The action density is
the multiplicative composite ``pi(a|s,g) ∝ prod_i pi_i(a|s)^{w_i(s,g)}`` (:mod:`hatrl.distributions`), itself
a diagonal Gaussian, so log-prob and entropy are closed form.

Networks (every size a keyword argument; two presets, :data:`PRESETS`):

* **primitives** ``pi_i(a|s)``: a shared trunk and, per primitive, a branch ending in a mean and a log-std head.
  The k branches are one :class:`BatchedMLP` (one GEMM/``bmm`` per layer over all k), not a loop of k small
  networks: faster at PPO's minibatch size, where per-op dispatch dominates, and no slower at a rollout's
  (``benchmarks/results/batched_primitives.md``). Log-stds are state dependent, as in MCP,
  but where MCP's output layer is linear they are squashed by ``tanh`` into ``[log_std_min, log_std_max]``, so
  that a maximized KL cannot collapse them.
* **gating** ``w(s, g) in (0, 1)^k``: k sigmoid outputs (as MCP: not normalized; their sum sets the composite's
  sharpness), from separate state and goal encoders, concatenated, then the head; with no encoders, one MLP on
  the concatenated ``(s, g)``.
* **critic** ``V(s, g)``: an MLP on the concatenated state and goal, the same size as the flat baseline's
  (:class:`~hatrl.policies.gaussian.GaussianPolicy`) so the methods differ only in the actor.

Sizes. ``preset="mcp"`` is MCP's architecture (its Fig. 3): trunk ``512 -> 256``, a ``256`` branch per primitive;
gating encoders ``512 -> 256`` for the state and for the goal, concatenated, ``256``. The default preset is
smaller: trunk ``256 -> 256``, each primitive's branch just its linear output layer (so every primitive is a
linear map of 256 shared features), gating one ``256 -> 256`` MLP on ``(s, g)``: in HAT pretraining on
AntContinuousGoal it learned as fast as the MCP sizes (``benchmarks/results/hat_transfer_ant.md``) at about half
their training cost per step (``benchmarks/results/hat_cost.md``), while 64- and 128-wide networks, cheaper
still, learned clearly slower (the same files).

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
from collections.abc import Mapping, Sequence
from itertools import pairwise

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from hatrl.algos.regularizers import (
    DEFAULT_DR_STD_GRAD,
    DEFAULT_KL_MAX,
    DEFAULT_UR_MODE,
    URMode,
    check_coefficients,
    hat_regularizer_loss,
)
from hatrl.distributions import (
    COMPOSITE_MAX_LOG_STD,
    composite_gaussian_log_w,
    normalized_entropy,
    softmax_entropy,
)
from hatrl.policies.base import Obs, Policy, PolicyEval, PolicyStep
from hatrl.policies.networks import LOG_2PI, check_hidden, mlp

_ACT_FN = {"tanh": torch.tanh, "relu": torch.relu, "elu": F.elu}

#: Network size presets (keyword arguments of :class:`MCPPolicy`, chosen with ``preset=``; explicit size
#: arguments override them). ``"default"``: see the module docstring for the measurement behind it. ``"mcp"``:
#: MCP's own sizes (Peng et al. 2019, Fig. 3).
PRESETS: dict[str, dict[str, tuple[int, ...]]] = {
    "default": {"primitive_trunk": (256, 256), "primitive_branch": (), "gating_state_hidden": (),
                "gating_goal_hidden": (), "gating_hidden": (256, 256)},
    "mcp": {"primitive_trunk": (512, 256), "primitive_branch": (256,), "gating_state_hidden": (512, 256),
            "gating_goal_hidden": (512, 256), "gating_hidden": (256,)},
}
DEFAULT_SIZES = PRESETS["default"]
MCP_SIZES = PRESETS["mcp"]


class BatchedMLP(nn.Module):
    """k MLPs of one shape on a shared input, computed together: ``x [B, in] -> [B, k, out]``.

    The first layer reads the shared input, so its weight is stored ``[in, k, out]`` and applied as a single
    ``[B, in] @ [in, k*out]`` GEMM (a free view: a ``[k, in, out]`` layout would need a 2 MB transpose copy per
    call at the default sizes, which cost 10x the matmul itself). Later layers hold ``[k, in, out]`` weights and
    run as one ``baddbmm`` over ``k``. Biases are ``[k, 1, out]``. Primitive ``i``'s layers are thus
    ``weights[0][:, i]`` and ``weights[l][i]`` (``l >= 1``), with biases ``biases[l][i, 0]``.

    Initialization matches :func:`hatrl.policies.networks.mlp` per primitive (orthogonal, gain ``sqrt 2`` on
    hidden layers, ``out_gain`` on the output, zero biases).
    """

    def __init__(self, k: int, in_dim: int, hidden: Sequence[int], out_dim: int, activation: str = "relu",
                 out_gain: float = 1.0) -> None:
        super().__init__()
        if activation not in _ACT_FN:
            raise ValueError(f"activation must be one of {sorted(_ACT_FN)}, got {activation!r}")
        check_hidden(hidden)
        dims = [in_dim, *hidden, out_dim]
        self.k, self.out_gain = k, out_gain
        shapes = [(in_dim, k, dims[1])] + [(k, a, b) for a, b in pairwise(dims[1:])]
        self.weights = nn.ParameterList(nn.Parameter(torch.empty(shape)) for shape in shapes)
        self.biases = nn.ParameterList(nn.Parameter(torch.zeros(k, 1, b)) for b in dims[1:])
        self.activation = _ACT_FN[activation]  # a function, not a module: no per-layer Module dispatch
        self.reset_parameters()

    def layer_weight(self, layer: int, i: int) -> Tensor:
        """Primitive ``i``'s weight ``[in, out]`` in ``layer`` (a view)."""
        w = self.weights[layer]
        return w[:, i] if layer == 0 else w[i]

    def reset_parameters(self, generator: torch.Generator | None = None) -> None:
        """(Re-)initialize in place, so optimizers keep pointing at the same tensors."""
        n = len(self.weights)
        with torch.no_grad():
            for layer in range(n):
                gain = self.out_gain if layer == n - 1 else math.sqrt(2)
                for i in range(self.k):  # init only, not the hot path
                    w = torch.empty_like(self.layer_weight(layer, i))
                    self.layer_weight(layer, i).copy_(nn.init.orthogonal_(w, gain, generator=generator))
                self.biases[layer].zero_()

    def forward(self, x: Tensor) -> Tensor:
        """``x [B, in] -> [B, k, out]``, a view of :meth:`forward_feature_major`'s result."""
        return self.forward_feature_major(x).permute(2, 0, 1)

    def forward_feature_major(self, x: Tensor) -> Tensor:
        """``x [B, in] -> [k, out, B]``: every layer computes ``W^T h^T``, so the batch is the contiguous dim.

        The GEMMs read the stored weights and biases through transposed views (BLAS takes the transposes as
        flags, no copy). The result suits what follows: the composite and the pairwise KLs reduce over ``k`` and
        broadcast over pairs, and with ``[k, A, B]`` their innermost contiguous run is ``A * B`` long, not ``A``.
        """
        w0, b0 = self.weights[0], self.biases[0]
        d_in, k, d_out = w0.shape
        # One addmm: bias [k, 1, out] and weight [in, k, out] flatten k-major alike, as free views.
        h = torch.addmm(b0.view(k * d_out, 1), w0.view(d_in, k * d_out).t(), x.t()).view(k, d_out, -1)
        for layer in range(1, len(self.weights)):  # (slicing a ParameterList would build a Module per call)
            w, b = self.weights[layer], self.biases[layer]
            h = torch.baddbmm(b.transpose(1, 2), w.transpose(1, 2), self.activation(h))
        return h


def linear_layers(net: nn.Module) -> list[nn.Linear]:
    """The ``nn.Linear`` layers of a network, input first."""
    return [m for m in net.modules() if isinstance(m, nn.Linear)]


def _reinit_mlp_(net: nn.Module, out_gain: float | None, generator: torch.Generator | None) -> None:
    """Re-initialize an :func:`~hatrl.policies.networks.mlp` in place with its original scheme.

    ``out_gain=None`` for a trunk (every layer hidden, gain ``sqrt 2``).
    """
    linears = linear_layers(net)
    with torch.no_grad():
        for j, lin in enumerate(linears):
            last = j == len(linears) - 1
            gain = out_gain if (last and out_gain is not None) else math.sqrt(2)
            nn.init.orthogonal_(lin.weight, gain, generator=generator)
            lin.bias.zero_()


def _out_dim(net: nn.Module, in_dim: int) -> int:
    linears = linear_layers(net)
    return linears[-1].out_features if linears else in_dim


def _box_dim(space: gym.Space, what: str) -> int:
    if not isinstance(space, gym.spaces.Box):
        raise TypeError(f"MCPPolicy needs a Box {what}, got {space}")
    return int(np.prod(space.shape))


class MCPPolicy(Policy):
    """Multiplicative compositional policy (MCP) with HAT's regularizers; see the module docstring.

    Args:
        observation_space: ``Dict`` with Box entries ``state_key`` and ``goal_key``; a plain Box (or a Dict
            without the goal) is taken as the state alone, and the gating then reads the state only.
        action_space: Box with ``A`` dims.
        preset: where the five sizes below come from when not given: ``"default"`` or ``"mcp"``
            (:data:`PRESETS`; see the module docstring).
        n_primitives: ``k`` (8 as in MCP and HAT).
        primitive_trunk: shared primitive trunk sizes (default 256, 256; MCP: 512, 256).
        primitive_branch: hidden sizes of each primitive's branch (default none: each primitive's branch is its
            own linear mean and log-std output layer on the trunk; MCP: 256).
        gating_state_hidden: gating's state encoder (default none; MCP: 512, 256).
        gating_goal_hidden: gating's goal encoder (default none; MCP: 512, 256). With neither encoder the gating
            is one MLP on the concatenated ``(s, g)``.
        gating_hidden: gating layers after the concatenation (default 256, 256; MCP: 256).
        critic_hidden: critic sizes (64, 64: the flat baseline's, so only the actor differs between methods).
        activation: primitives and gating (MCP, Fig. 3: "ReLU activation is used for all hidden units").
        critic_activation: critic (tanh, as the flat baseline).
        log_std_min, log_std_max: bounds of every primitive's log-std. ``-4`` (std 0.018, ~1% of a ``[-1, 1]``
            action box: as precise as a primitive needs) to ``1`` (std 2.7: as broad as exploration needs). The
            bound is what keeps a maximized KL from collapsing a std to 0.
        state_dependent_std: whether each primitive's log-std is a function of the state (an output of its
            branch, as MCP's) or one parameter per primitive and action dimension (as the flat baseline's).
        gating_init_weight: every gate's initial weight (the head's output bias is its logit; 0.5: MCP's
            sigmoid(0)). The composite's precision is ``sum_i w_i / sigma_i^2``, so gates that start below 1 can
            shrink the composite's noise by opening, much faster than a log-std parameter moves; gates that start
            near 1 leave the noise to the primitives' log-stds.
        gating_std_grad: whether the gating's gradient reaches the composite through its std as well as its
            mean (``True``, the exact gradient). ``False`` stops the std path: the policy is the same
            distribution, the primitives and the critic get the same gradient, but the gating learns only
            *which* primitives to follow, not how sharp their product is; the sharpness is the primitives'
            log-stds' to learn. Why it exists: PPO lowers a policy's noise steadily, and through the gates
            it does so by opening all of them together. Under Adam that common push moves the gating's
            output bias at about one learning rate per step, so the gates saturate (0.95 -> 0.9999 within
            1M steps on AntContinuousGoal, ``benchmarks/results/calibration.md``). A saturated gate has
            ``dw/dlogit ~ 0`` and weights the primitives evenly, so the gating cannot steer any more. Only a
            goal-blind composite is left, and on a goal task it stands still. Its cost: nothing then holds the
            gates' common level, so once they spread apart the composite can grow noisier than the PPO objective
            would have it. Measured on the ant: entropy -6.7 -> -4.0 between 768k and 1M steps, while the
            primitives' log-stds kept falling.
        log_std_mean_grad: whether the primitives' log-stds get the gradient of the composite's *mean* too
            (``True``, the exact gradient): the mean weights primitive ``i`` by ``p_i = (w_i / sigma_i^2) /
            sum_j (w_j / sigma_j^2)``, so its log-std also moves the mean, by ``-2 p_i (mu_i - mean)``.
            ``False`` stops that path: the same distribution, the same gradients into the means, the gating and
            the critic, and the log-stds learn only how sharp the composite is. Why it exists: once the
            primitives' means are apart (DR's bound holds them ~4.5 of their own stds apart), the mean path's
            term is several times the std path's in size and of random sign (it goes with the sampled noise
            ``z``, the std path with ``z^2 - 1``). Adam divides by the gradient's running size, so the log-stds
            then move a few times slower than the flat policy's one log-std: on the ramped walker the composite
            kept ~2.5x the flat policy's noise at 1M steps, while one primitive alone sharpens as fast as the
            flat policy (``benchmarks/results/calibration.md``, findings item 21). Measured with it: the noise
            follows the flat policy's, but the skill at 1M did not rise (walker 0.93 against 0.73 slopes over
            3 seeds, ant 4.5 against 6.0 goals over 2), so the default stays the exact gradient.
        gating_normalized: whether the composite reads the gates rescaled to a fixed sum, ``k *
            gating_init_weight`` (``True``), instead of as they are (``False``, MCP's rule). Rescaled, the gates
            set only how the primitives are mixed, not how sharp their product is: ``pi ~ prod_i
            pi_i^(s w_i / sum w)``, the composite's mean unchanged (it depends on the gates' ratios only), its
            precision ``s sum_i (w_i / sum w) / sigma_i^2``. The gradient stays exact, and neither saturating
            all gates (the exact gradient's failure) nor closing them all (``gating_std_grad=False``'s) changes
            the composite's noise. It equals MCP's rule at initialization, when every gate is at
            ``gating_init_weight``. UR and the logged weights use the gates as they are.
        log_std_init: every primitive's initial log-std (0: unit std, as the flat baseline; with 8 weights at
            0.5 the composite then starts at std 0.5).
        composite_log_std_max: cap on the composite's log-std when all gates close
            (:data:`hatrl.distributions.COMPOSITE_MAX_LOG_STD`; ``None``: no cap).
        mean_init_gain: orthogonal gain of the primitives' output layer (0.01: near-zero initial means, the PPO
            practice of Andrychowicz et al. 2021).
        alpha, beta, kl_max, ur_mode, dr_std_grad: HAT's regularizer settings, see
            :mod:`hatrl.algos.regularizers` (``dr_std_grad``: whether DR's gradient reaches the stds; the
            defaults of ``kl_max``, ``ur_mode`` and ``dr_std_grad`` are defined there). ``alpha = beta = 0``
            (the default: the regularizers off) is MCP's own pretraining, and the setting for transfer (J_RL
            only); HAT's values are the ``hat`` method's (:mod:`hatrl.methods.hat`). Plain attributes: a
            schedule may change them between phases.
        gating_init_gain: orthogonal gain of the gating's output layer, at construction and when
            :meth:`reset_gating` re-initializes it for transfer. ``0.01`` (default, the PPO practice for output
            layers): every gate starts at ``gating_init_weight`` whatever the state and goal. Together with
            near-zero primitive means (``mean_init_gain``) that start is symmetric: every primitive gets the same
            gradient (each is weighted by the same gate), so they stay alike, and the gating's own gradient,
            through the differences of the primitives' means, is near zero. The composite then learns as a
            goal-blind policy until DR's push and the initial noise break the symmetry. A gain near ``1`` starts
            the gates varying with ``(s, g)`` (logits of std ~1 around their bias), so each primitive is trained
            most on the goals where its gate is open and the primitives specialize from the first update.
        gating_temperature: ``T``, the gates are ``sigmoid(head(s, g) / T)``. ``1`` (default): MCP's gating.
            Adam steps each parameter by about one learning rate whatever its gradient's size, so below 1 the
            logits move ``1 / T`` times faster per update than at 1: the gating learns faster than the primitives
            it selects, at the same learning rate. Why it exists: on the ant (``benchmarks/results/calibration.md``,
            findings item 11) the primitives learned to walk (two of eight, each alone, walked 13.2 and 10.5 m in
            500 steps at 819k) while the gates stayed within 0.2-0.5 of each other and mixed them: the composite's
            mean averaged the primitives out (rms action 0.04) and it moved 3.2 m. Not calibrated yet: a wider DR
            bound fixed that without it (item 11). The initial bias is scaled with ``T`` (every gate still starts
            at ``gating_init_weight``); the initial spread of the logits is ``gating_init_gain / T``.
        state_key, goal_key: the Dict keys.
    """

    def __init__(self, observation_space: gym.Space, action_space: gym.spaces.Box, *, preset: str = "default",
                 n_primitives: int = 8, primitive_trunk: Sequence[int] | None = None,
                 primitive_branch: Sequence[int] | None = None, gating_state_hidden: Sequence[int] | None = None,
                 gating_goal_hidden: Sequence[int] | None = None, gating_hidden: Sequence[int] | None = None,
                 critic_hidden: Sequence[int] = (64, 64),
                 activation: str = "relu", critic_activation: str = "tanh", log_std_min: float = -4.0,
                 log_std_max: float = 1.0, log_std_init: float = 0.0,
                 composite_log_std_max: float | None = COMPOSITE_MAX_LOG_STD, mean_init_gain: float = 0.01,
                 alpha: float = 0.0, beta: float = 0.0, kl_max: float | None = DEFAULT_KL_MAX,
                 ur_mode: URMode = DEFAULT_UR_MODE, dr_std_grad: bool = DEFAULT_DR_STD_GRAD,
                 state_dependent_std: bool = True, gating_init_weight: float = 0.5,
                 gating_std_grad: bool = True, log_std_mean_grad: bool = True, gating_normalized: bool = False,
                 gating_init_gain: float = 0.01,
                 gating_temperature: float = 1.0,
                 state_key: str = "state",
                 goal_key: str = "goal") -> None:
        super().__init__()
        if preset not in PRESETS:
            raise ValueError(f"preset must be one of {sorted(PRESETS)}, got {preset!r}")
        given = {"primitive_trunk": primitive_trunk, "primitive_branch": primitive_branch,
                 "gating_state_hidden": gating_state_hidden, "gating_goal_hidden": gating_goal_hidden,
                 "gating_hidden": gating_hidden}
        sizes = {name: tuple(v if v is not None else PRESETS[preset][name]) for name, v in given.items()}
        primitive_trunk, primitive_branch = sizes["primitive_trunk"], sizes["primitive_branch"]
        gating_state_hidden, gating_goal_hidden = sizes["gating_state_hidden"], sizes["gating_goal_hidden"]
        gating_hidden = sizes["gating_hidden"]
        self.sizes = sizes  # the resolved network sizes
        if n_primitives < 1:
            raise ValueError(f"n_primitives must be >= 1, got {n_primitives}")
        if not log_std_min < log_std_init < log_std_max:
            raise ValueError(f"need log_std_min < log_std_init < log_std_max, got "
                             f"{log_std_min}, {log_std_init}, {log_std_max}")
        check_coefficients(alpha, beta, kl_max)
        self.state_key, self.goal_key = state_key, goal_key
        if isinstance(observation_space, gym.spaces.Dict):
            if state_key not in observation_space.spaces:
                raise TypeError(f"MCPPolicy's Dict observation needs a {state_key!r} entry, got "
                                f"{list(observation_space.spaces)}")
            self.state_dim = _box_dim(observation_space[state_key], f"observation[{state_key!r}]")
            has_goal = goal_key in observation_space.spaces
            self.goal_dim = _box_dim(observation_space[goal_key], f"observation[{goal_key!r}]") if has_goal else 0
            self._dict_obs = True
        else:
            self.state_dim, self.goal_dim, self._dict_obs = _box_dim(observation_space, "observation"), 0, False
        self.action_dim = _box_dim(action_space, "action space")
        self.n_primitives = k = n_primitives
        self.log_std_min, self.log_std_max = float(log_std_min), float(log_std_max)
        # Saved with the checkpoint so a transfer can check that the primitives it loads mean the same thing.
        self.register_buffer("primitive_log_std_bounds", torch.tensor([self.log_std_min, self.log_std_max]))
        self.composite_log_std_max = composite_log_std_max
        self.activation_name = activation
        self.alpha, self.beta, self.kl_max, self.ur_mode = float(alpha), float(beta), kl_max, ur_mode
        self.dr_std_grad = dr_std_grad

        if not isinstance(state_dependent_std, bool):
            raise ValueError(f"state_dependent_std must be true or false, got {state_dependent_std!r}")
        self.state_dependent_std = state_dependent_std
        trunk = mlp(self.state_dim, primitive_trunk, None, activation)
        branch = BatchedMLP(k, _out_dim(trunk, self.state_dim), primitive_branch,
                            (2 if state_dependent_std else 1) * self.action_dim, activation, out_gain=mean_init_gain)
        self.primitives = nn.ModuleDict({"trunk": trunk, "branch": branch})
        if not state_dependent_std:  # one pre-tanh log-std per primitive and action dimension
            self.primitives["log_std"] = _PrimitiveLogStd(k, self.action_dim)
        # The log-std head's bias (or the state-independent log-std's pre-activation) starts where tanh-squashing
        # gives log_std_init.
        frac = (log_std_init - log_std_min) / (log_std_max - log_std_min)
        self._log_std_bias = math.atanh(2.0 * frac - 1.0)
        self._init_log_std_bias()

        enc_s = mlp(self.state_dim, gating_state_hidden, None, activation)
        gating = {"state": enc_s}
        head_in = _out_dim(enc_s, self.state_dim)
        if self.goal_dim:
            gating["goal"] = mlp(self.goal_dim, gating_goal_hidden, None, activation)
            head_in += _out_dim(gating["goal"], self.goal_dim)
        if not (isinstance(gating_init_gain, int | float) and 0.0 <= gating_init_gain <= 10.0):
            raise ValueError(f"gating_init_gain must lie in [0, 10] (the orthogonal gain of the gating's output "
                             f"layer), got {gating_init_gain!r}")
        self.gating_init_gain = float(gating_init_gain)
        if not (isinstance(gating_temperature, int | float) and 0.01 <= gating_temperature <= 100.0):
            raise ValueError(f"gating_temperature must lie in [0.01, 100] (the gates are sigmoid(logits / T)), got "
                             f"{gating_temperature!r}")
        self.gating_temperature = float(gating_temperature)
        # out_gain 0.01 (default): logits start near their bias, every w near gating_init_weight, every primitive
        # used alike; a larger gain starts the gates varying with (s, g) (see gating_init_gain).
        gating["head"] = mlp(head_in, gating_hidden, k, activation, out_gain=self.gating_init_gain)
        self.gating = nn.ModuleDict(gating)
        if not (isinstance(gating_init_weight, int | float) and 0.0 < gating_init_weight < 1.0):
            raise ValueError(f"gating_init_weight must lie in (0, 1) (every gate's initial sigmoid output), got "
                             f"{gating_init_weight!r}")
        self.gating_init_weight = float(gating_init_weight)
        if not isinstance(gating_std_grad, bool):
            raise ValueError(f"gating_std_grad must be true or false, got {gating_std_grad!r}")
        self.gating_std_grad = gating_std_grad
        if not isinstance(log_std_mean_grad, bool):
            raise ValueError(f"log_std_mean_grad must be true or false, got {log_std_mean_grad!r}")
        self.log_std_mean_grad = log_std_mean_grad
        if not isinstance(gating_normalized, bool):
            raise ValueError(f"gating_normalized must be true or false, got {gating_normalized!r}")
        self.gating_normalized = gating_normalized
        self._log_gate_sum = math.log(n_primitives * self.gating_init_weight)
        self._init_gating_bias()

        self.critic = mlp(self.state_dim + self.goal_dim, critic_hidden, 1, critic_activation, out_gain=1.0)
        self._gating_reads_concat = bool(self.goal_dim) and not gating_state_hidden and not gating_goal_hidden
        self._log_prob_const = 0.5 * LOG_2PI * self.action_dim  # -log p(a) = sum(z^2/2 + log_std) + this
        self._entropy_const = 0.5 * (1.0 + LOG_2PI) * self.action_dim  # entropy = sum(log_std) + this

    # ---- the networks ----

    def _init_gating_bias(self) -> None:
        """The gating head's output bias at ``T * logit(gating_init_weight)`` (0 for the default 1/2), so that
        every gate starts at ``gating_init_weight`` whatever the temperature ``T``."""
        w0 = self.gating_init_weight
        with torch.no_grad():
            linear_layers(self.gating["head"])[-1].bias.fill_(self.gating_temperature * math.log(w0 / (1.0 - w0)))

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
        """Gating pre-activations ``[B, k]`` (the head's output over ``gating_temperature``); ``w =
        sigmoid(logits)``. ``sg``: ``cat([s, g])`` if already made."""
        if g is None:
            out = self.gating["head"].forward(self.gating["state"].forward(s))
        elif self._gating_reads_concat:  # no encoders: the head reads (s, g) itself
            out = self.gating["head"].forward(torch.cat([s, g], dim=-1) if sg is None else sg)
        else:
            out = self.gating["head"].forward(
                torch.cat([self.gating["state"].forward(s), self.gating["goal"].forward(g)], dim=-1))
        return out if self.gating_temperature == 1.0 else out / self.gating_temperature

    def _forward(self, obs: Obs) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor]:
        """``(mean [B, A], log_std [B, A], w [B, k], mu [B, k, A], prim_log_std [B, k, A], value [B])``."""
        s, g = self._split(obs)
        sg = s if g is None else torch.cat([s, g], dim=-1)  # the critic's input (the gating head's, if no encoders)
        mu, prim_log_std = self.primitive_params(s)
        # logsigmoid is exact where sigmoid underflows to 0, so the composite never sees log(0).
        log_w = F.logsigmoid(self.gating_logits(s, g, sg))
        mean, log_std = composite_gaussian_log_w(mu, prim_log_std, self.composite_log_weights(log_w),
                                                 self.composite_log_std_max, weights_std_grad=self.gating_std_grad,
                                                 log_std_mean_grad=self.log_std_mean_grad)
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
                                             kl_max=self.kl_max, ur_mode=self.ur_mode,
                                             dr_std_grad=self.dr_std_grad)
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
        _reinit_mlp_(self.gating["state"], None, gen)
        if "goal" in self.gating:
            _reinit_mlp_(self.gating["goal"], None, gen)
        _reinit_mlp_(self.gating["head"], self.gating_init_gain, gen)
        self._init_gating_bias()

    def reset_group(self, name: str) -> None:
        """Re-initialize group ``name`` in place (the engine's hook; it also drops the group's Adam state)."""
        if name == "gating":
            self.reset_gating()
        elif name == "primitives":
            _reinit_mlp_(self.primitives["trunk"], None, None)
            self.primitives["branch"].reset_parameters()
            self._init_log_std_bias()
        elif name == "critic":
            _reinit_mlp_(self.critic, 1.0, None)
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
