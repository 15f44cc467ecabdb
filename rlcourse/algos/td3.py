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
from rlcourse.training import Callbacks


@dataclass
class TD3Config(ddpg.DDPGConfig):
    """DDPG's hyperparameters with TD3's three fixes on (the paper's values)."""

    clipped_double_q: bool = True
    policy_delay: int = 2
    target_policy_noise: float = 0.2
    target_noise_clip: float = 0.5


ACTION_SPACES = ddpg.ACTION_SPACES

# Tuned defaults per environment (see the command in each shipped run's config.json).
DEFAULTS: dict[str, dict] = {
    # [64, 64] networks: RL Zoo's [400, 300] cost 4x the time per update here and scored the
    # same (TD3 seed 0: -133.46 with [400, 300], -135.55 with [64, 64] over 100 test episodes).
    "Pendulum-v1": {"total_steps": 20_000, "learning_starts": 1_000, "buffer_size": 200_000,
                    "actor_hidden_sizes": [64, 64], "critic_hidden_sizes": [64, 64],
                    "eval_interval": 2_000, "eval_episodes": 10},
    # RL Zoo's settings (gamma 0.98, a memory of 200k, noise 0.1, 300k steps) with networks of
    # [256, 256] instead of [400, 300] (about half the arithmetic per update); the greedy
    # evaluations every 10k steps keep the best actor and stop at 250.
    # notebooks/agents/td3-LunarLanderContinuous-v3 (seed 0): see lesson 07, section 7.
    "LunarLanderContinuous-v3": {"total_steps": 300_000, "learning_starts": 10_000,
                                 "gamma": 0.98, "buffer_size": 200_000,
                                 "actor_hidden_sizes": [256, 256],
                                 "critic_hidden_sizes": [256, 256], "eval_interval": 10_000,
                                 "eval_episodes": 20, "stop_return": 250.0},
    # The LunarLanderContinuous settings again, for 500k steps instead of RL Zoo's 1M: with
    # [256, 256] networks an update takes 7 to 13 ms on one core (benchmarks/ddpg_speed.py, two
    # machines), so 1M would not fit in 2 hours.
    # notebooks/agents/td3-BipedalWalker-v3 (seed 0) was stopped by Ctrl-C at 261,499 steps
    # (4,475 s on a shared machine) and kept the actor of step 220k: 273.46 over 100 test
    # episodes. Nothing here depends on total_steps, so --total-steps 260000 trains it again.
    "BipedalWalker-v3": {**ddpg.WALKER_SETTINGS, "total_steps": 500_000},
    # The BipedalWalker settings on the hardcore course (stumps, pits and stairs; 2,000 steps
    # before the time limit truncates). A budget of 1M steps is more than 2 hours here: the
    # evaluations keep the best actor when Ctrl-C stops the run. notebooks/agents/
    # td3-BipedalWalkerHardcore-v3 (seed 0) was stopped at 388,059 steps (6,466 s) and kept the
    # actor of step 320k, which stands rather than walks: -13.00 over 100 test episodes.
    "BipedalWalkerHardcore-v3": {**ddpg.WALKER_SETTINGS, "total_steps": 1_000_000},
}


def train(config: TD3Config, progress: bool | None = None, callbacks: Callbacks | None = None,
          update_fn: ddpg.UpdateFn | None = None) -> ddpg.TrainResult:
    """Train a deterministic actor with TD3 (``rlcourse.algos.ddpg.train`` with these
    settings; the checkpoint says ``td3``)."""
    return ddpg.train(config, progress, callbacks, update_fn, algo="td3")


def act_fn_from_checkpoint(checkpoint: dict[str, Any], env_id: str,
                           deterministic: bool = True) -> ActFn:
    """The trained deterministic policy as ``actions = act_fn(observations)``."""
    return ddpg.act_fn_from_checkpoint(checkpoint, env_id, deterministic)
