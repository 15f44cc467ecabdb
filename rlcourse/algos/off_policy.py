"""What DQN and DDPG (with TD3) share: learning off-policy from a replay memory.

``OffPolicyConfig`` holds the settings of that loop, checked once: the copies stepped, the
memory's capacity, the random steps before learning starts, the minibatch, the discount, the
target networks' Polyak coefficient and how often rounds of gradient steps come. Each
algorithm's config derives from it and sets its own defaults.
"""

from __future__ import annotations

from dataclasses import dataclass

from rlcourse.training import RunConfig


@dataclass
class OffPolicyConfig(RunConfig):
    """The settings of a replay-memory learner (DQN's, DDPG's and TD3's)."""

    num_envs: int = 1
    """Copies of the environment stepped in lockstep."""
    buffer_size: int = 1_000_000
    """N: capacity of the replay memory, in transitions."""
    learning_starts: int = 10_000
    """Steps before the first update (the memory fills meanwhile)."""
    batch_size: int = 256
    """Minibatch size."""
    gamma: float = 0.99
    tau: float = 0.005
    """Polyak coefficient of the target networks, ``theta' <- tau theta + (1 - tau) theta'``."""
    train_freq: int = 1
    """Environment steps between rounds of gradient steps."""
    gradient_steps: int = 1
    """Gradient steps per round."""

    def checks(self) -> list[tuple[bool, str]]:
        """The shared settings' ranges (an algorithm adds its own to these)."""
        return [
            (self.num_envs >= 1, "num_envs must be at least 1"),
            (self.batch_size >= 1, "batch_size must be at least 1"),
            (self.buffer_size >= self.batch_size, "buffer_size must be at least batch_size"),
            (self.learning_starts >= 0, "learning_starts must be non-negative"),
            (0.0 <= self.gamma <= 1.0, "gamma must lie in [0, 1]"),
            (0.0 < self.tau <= 1.0, "tau must lie in (0, 1]"),
            (self.train_freq >= 1, "train_freq must be at least 1"),
            (self.gradient_steps >= 1, "gradient_steps must be at least 1"),
        ]
