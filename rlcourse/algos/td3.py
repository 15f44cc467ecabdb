"""TD3 (Fujimoto et al. 2018, "Addressing Function Approximation Error in Actor-Critic
Methods"): DDPG with its three fixes switched on.

The loop, the update and the networks are ``rlcourse.algos.ddpg``'s; this module only sets
TD3's defaults: clipped double-Q (two critics, the target takes the smaller), a policy delay of
2 (the actor and the targets move every second critic update) and target policy smoothing
(noise 0.2 clipped at 0.5, as fractions of half the action range). Each fix stays a switch, so
``rlcourse train td3 --set policy_delay=1`` removes one of them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rlcourse.algos import ddpg
from rlcourse.evaluation import ActFn
from rlcourse.hyperparameters import defaults
from rlcourse.training import Callbacks


@dataclass
class TD3Config(ddpg.DDPGConfig):
    """DDPG's hyperparameters with TD3's three fixes on (the paper's values)."""

    clipped_double_q: bool = True
    policy_delay: int = 2
    target_policy_noise: float = 0.2
    target_noise_clip: float = 0.5


ACTION_SPACES = ddpg.ACTION_SPACES

# Tuned defaults per environment (anything not listed keeps the dataclass default), kept as
# data with each one's command, result and notes in rlcourse/hyperparameters/td3.py.

DEFAULTS: dict[str, dict] = defaults("td3")


def train(config: TD3Config, progress: bool | None = None, callbacks: Callbacks | None = None,
          update_fn: ddpg.UpdateFn | None = None) -> ddpg.TrainResult:
    """Train a deterministic actor with TD3 (``rlcourse.algos.ddpg.train`` with these
    settings; the checkpoint says ``td3``)."""
    return ddpg.train(config, progress, callbacks, update_fn, algo="td3")


def act_fn_from_checkpoint(checkpoint: dict[str, Any], env_id: str,
                           deterministic: bool = True) -> ActFn:
    """The trained deterministic policy as ``actions = act_fn(observations)``."""
    return ddpg.act_fn_from_checkpoint(checkpoint, env_id, deterministic)
