"""Networks: an MLP trunk with categorical or Gaussian policy heads, and a value network.

Every policy maps a batch of observations ``(B, obs_dim)`` to a ``torch.distributions``
object over actions, so one training loop serves discrete and continuous action spaces:

* categorical: ``pi(a|s) = softmax(f_theta(s))_a``, actions ``(B,)`` int64;
* Gaussian: ``pi(a|s) = N(mu_theta(s), diag(sigma^2))`` with a state-independent learned
  ``log sigma``, actions ``(B, act_dim)``; ``log_prob`` sums over action dimensions.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from torch.distributions import Categorical, Distribution, Independent, Normal

ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU}


def mlp(sizes: list[int], activation: str = "tanh", output_gain: float = 1.0) -> nn.Sequential:
    """``Linear -> act -> ... -> Linear`` over ``sizes = [in, hidden..., out]``.

    Weights use orthogonal initialisation (gain sqrt 2 in hidden layers, ``output_gain`` in the
    last one), the common choice for policy-gradient methods; biases start at zero.
    """
    if len(sizes) < 2 or any(int(s) <= 0 for s in sizes):
        raise ValueError(f"sizes must list at least two positive layer widths, got {sizes}")
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        linear = nn.Linear(sizes[i], sizes[i + 1])
        last = i == len(sizes) - 2
        nn.init.orthogonal_(linear.weight, gain=output_gain if last else np.sqrt(2))
        nn.init.zeros_(linear.bias)
        layers.append(linear)
        if not last:
            layers.append(ACTIVATIONS[activation]())
    return nn.Sequential(*layers)


@dataclass
class PolicySpec:
    """Everything needed to rebuild a policy network from a checkpoint."""

    kind: str  # "categorical" or "gaussian"
    obs_dim: int
    act_dim: int
    hidden_sizes: list[int] = field(default_factory=lambda: [64, 64])
    activation: str = "tanh"
    action_low: list[float] | None = None
    action_high: list[float] | None = None
    init_log_std: float = -0.5

    def to_dict(self) -> dict:
        """Plain-data form, safe for ``torch.load(weights_only=True)`` and JSON."""
        return asdict(self)


class CategoricalPolicy(nn.Module):
    """``pi(a|s) = softmax(logits(s))`` over ``act_dim`` discrete actions."""

    def __init__(self, spec: PolicySpec) -> None:
        super().__init__()
        self.spec = spec
        self.logits_net = mlp([spec.obs_dim, *spec.hidden_sizes, spec.act_dim], spec.activation,
                              output_gain=0.01)

    def distribution(self, obs: torch.Tensor) -> Distribution:
        """Action distribution for observations ``(B, obs_dim)``; samples have shape ``(B,)``."""
        return Categorical(logits=self.logits_net(obs))

    def act(self, obs: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        """Sample (or, with ``deterministic``, take the most probable) action, shape ``(B,)``."""
        logits = self.logits_net(obs)
        if deterministic:
            return logits.argmax(dim=-1)
        return Categorical(logits=logits).sample()


class GaussianPolicy(nn.Module):
    """``pi(a|s) = N(mu(s), diag(exp(log_std))^2)``; actions are clipped to the bounds by the
    environment wrapper, never inside the log-probability."""

    def __init__(self, spec: PolicySpec) -> None:
        super().__init__()
        self.spec = spec
        self.mean_net = mlp([spec.obs_dim, *spec.hidden_sizes, spec.act_dim], spec.activation,
                            output_gain=0.01)
        self.log_std = nn.Parameter(torch.full((spec.act_dim,), float(spec.init_log_std)))

    def distribution(self, obs: torch.Tensor) -> Distribution:
        """Diagonal Gaussian over ``(B, act_dim)``; ``log_prob`` returns shape ``(B,)``."""
        return Independent(Normal(self.mean_net(obs), self.log_std.exp()), 1)

    def act(self, obs: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        """Sample an action ``(B, act_dim)``, or the mean with ``deterministic``."""
        mean = self.mean_net(obs)
        if deterministic:
            return mean
        return mean + self.log_std.exp() * torch.randn_like(mean)


class ValueNetwork(nn.Module):
    """``V_w(s)``: observations ``(B, obs_dim)`` to values ``(B,)``."""

    def __init__(self, obs_dim: int, hidden_sizes: list[int], activation: str = "tanh") -> None:
        super().__init__()
        self.net = mlp([obs_dim, *hidden_sizes, 1], activation, output_gain=1.0)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Values of shape ``(B,)``."""
        return self.net(obs).squeeze(-1)


Policy = CategoricalPolicy | GaussianPolicy


def policy_spec_for(
    observation_space: gym.Space,
    action_space: gym.Space,
    hidden_sizes: list[int],
    activation: str = "tanh",
    init_log_std: float = -0.5,
) -> PolicySpec:
    """Choose the policy head that fits the action space.

    Accepted: a ``Box`` or ``Discrete`` observation space (``Discrete`` is one-hot encoded), and a
    ``Discrete`` (categorical head) or 1-D ``Box`` (Gaussian head) action space.
    """
    obs_dim = observation_dim(observation_space)
    if isinstance(action_space, gym.spaces.Discrete):
        return PolicySpec("categorical", obs_dim, int(action_space.n), list(hidden_sizes),
                          activation)
    if isinstance(action_space, gym.spaces.Box) and len(action_space.shape) == 1:
        return PolicySpec("gaussian", obs_dim, int(action_space.shape[0]), list(hidden_sizes),
                          activation, action_space.low.tolist(), action_space.high.tolist(),
                          init_log_std)
    raise ValueError(
        f"unsupported action space {action_space}: policies accept Discrete or a 1-D Box"
    )


def observation_dim(observation_space: gym.Space) -> int:
    """Length of the flat observation vector the networks see."""
    if isinstance(observation_space, gym.spaces.Discrete):
        return int(observation_space.n)
    if isinstance(observation_space, gym.spaces.Box) and len(observation_space.shape) == 1:
        return int(observation_space.shape[0])
    raise ValueError(
        f"unsupported observation space {observation_space}: networks accept Discrete or a 1-D Box"
    )


def observation_to_tensor(obs: np.ndarray, observation_space: gym.Space) -> torch.Tensor:
    """A batch of observations ``(B, ...)`` as float32 ``(B, obs_dim)`` (one-hot for Discrete)."""
    if isinstance(observation_space, gym.spaces.Discrete):
        index = torch.as_tensor(np.asarray(obs), dtype=torch.int64).reshape(-1)
        return nn.functional.one_hot(index, int(observation_space.n)).float()
    return torch.as_tensor(np.asarray(obs), dtype=torch.float32).reshape(len(obs), -1)


def build_policy(spec: PolicySpec | dict) -> Policy:
    """Build the policy network that ``spec`` (a ``PolicySpec`` or its ``to_dict()``) describes."""
    if isinstance(spec, dict):
        spec = PolicySpec(**spec)
    if spec.kind == "categorical":
        return CategoricalPolicy(spec)
    if spec.kind == "gaussian":
        return GaussianPolicy(spec)
    raise ValueError(f"policy kind must be 'categorical' or 'gaussian', got {spec.kind!r}")
