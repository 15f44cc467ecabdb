"""The runs that pin the algorithm layer: fixed seeds, small budgets, every code path.

``python tests/refactor_pins.py [NAME ...]`` writes the pins; ``tests/test_refactor_pins.py``
checks that the code still produces the same numbers. They were written before each refactor
of the trainers (REINFORCE and DQN before the shared pieces left ``dqn.py``; A2C, PPO,
actor-critic, DDPG, TD3 and A3C before ``rlcourse.training.TrainingSession``).

torch picks its kernels by the instruction set, and AVX2 and AVX-512 kernels round sums
differently, which changes a DQN run after a few hundred updates. The pins are therefore
computed in a child process whose kernels are held to AVX2 (``PINNED_ISA``: torch's own
kernels, MKL's and oneDNN's), which every x86-64 machine the course is tested on has, so
one file holds on all of them.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import torch

DATA = Path(__file__).parent / "data"
PINS = DATA / "refactor_pins.json"
PINNED_ISA = {"ATEN_CPU_CAPABILITY": "avx2", "MKL_ENABLE_INSTRUCTIONS": "AVX2",
              "ONEDNN_MAX_CPU_ISA": "AVX2"}

RUNS: dict[str, tuple[str, dict]] = {
    "reinforce-cartpole": ("reinforce", {"env_id": "CartPole-v1", "total_steps": 8_000,
                                         "baseline": True, "normalize_advantages": True,
                                         "anneal_alpha": True}),
    "reinforce-gaussian": ("reinforce", {"env_id": "rlcourse/ContinuousCartPole-v0",
                                         "total_steps": 4_000, "baseline": True,
                                         "discount_weighting": True, "max_grad_norm": 1.0}),
    "dqn-cartpole-defaults": ("dqn", {"env_id": "CartPole-v1", "total_steps": 4_000,
                                      "learning_starts": 500, "eval_interval": 2_000,
                                      "eval_episodes": 3}),
    "dqn-cartpole-dueling-hard": ("dqn", {"env_id": "CartPole-v1", "total_steps": 3_000,
                                          "num_envs": 2, "learning_starts": 300,
                                          "dueling": True, "loss": "mse",
                                          "target_update_interval": 200, "batch_size": 16}),
    "dqn-lander-nstep": ("dqn", {"env_id": "LunarLander-v3", "total_steps": 3_000,
                                 "learning_starts": 500}),
    "dqn-flappy-pixels": ("dqn", {"env_id": "rlcourse/FlappyBirdPixels-v0",
                                  "total_steps": 1_200, "learning_starts": 400,
                                  "buffer_size": 2_000, "eval_interval": 0}),
    # Pinned before the shared training session (rlcourse.training.TrainingSession) replaced
    # each trainer's own loop tail: every actor-critic, PPO, DDPG / TD3 and A3C code path.
    "a2c-cartpole-keep-best": ("a2c", {"env_id": "CartPole-v1", "total_steps": 4_000,
                                       "eval_interval": 1_500, "eval_episodes": 3}),
    "a2c-gaussian-normalized": ("a2c", {"env_id": "rlcourse/ContinuousCartPole-v0",
                                        "total_steps": 3_000, "num_envs": 4,
                                        "normalize_observations": True,
                                        "normalize_advantage": True, "shared_trunk": True,
                                        "gae_lambda": 0.9, "optimizer": "rmsprop",
                                        "eval_interval": 1_000, "eval_episodes": 2}),
    "ppo-cartpole-keep-best": ("ppo", {"env_id": "CartPole-v1", "total_steps": 4_096,
                                       "num_envs": 4, "n_steps": 256, "eval_interval": 2_048,
                                       "eval_episodes": 3, "anneal_lr": True}),
    "ppo-gaussian-details": ("ppo", {"env_id": "rlcourse/ContinuousCartPole-v0",
                                     "total_steps": 3_072, "num_envs": 2, "n_steps": 256,
                                     "normalize_observations": True,
                                     "normalize_rewards": True, "clip_range_vf": 0.2,
                                     "target_kl": 0.02, "ent_coef": 0.01}),
    "actor-critic-td": ("actor-critic", {"env_id": "CartPole-v1", "total_steps": 2_000,
                                         "psi": "td", "eval_interval": 1_000,
                                         "eval_episodes": 2}),
    "actor-critic-q": ("actor-critic", {"env_id": "CartPole-v1", "total_steps": 2_000,
                                        "psi": "q"}),
    "actor-critic-advantage": ("actor-critic", {"env_id": "CartPole-v1",
                                                "total_steps": 2_000, "psi": "advantage",
                                                "max_grad_norm": 1.0, "ent_coef": 0.01}),
    "actor-critic-return": ("actor-critic", {"env_id": "CartPole-v1", "total_steps": 2_000,
                                             "psi": "return"}),
    "ddpg-pendulum-keep-best": ("ddpg", {"env_id": "Pendulum-v1", "total_steps": 1_400,
                                         "learning_starts": 400, "batch_size": 64,
                                         "eval_interval": 700, "eval_episodes": 2}),
    "ddpg-pendulum-ou-warmup": ("ddpg", {"env_id": "Pendulum-v1", "total_steps": 1_200,
                                         "learning_starts": 300, "batch_size": 32,
                                         "exploration_noise": "ornstein-uhlenbeck",
                                         "critic_warmup_steps": 200,
                                         "exploration_final_sigma": 0.05}),
    "td3-pendulum": ("td3", {"env_id": "Pendulum-v1", "total_steps": 1_200,
                             "learning_starts": 300, "batch_size": 64,
                             "eval_interval": 600, "eval_episodes": 2}),
    # One worker, no evaluation: the only A3C run whose result does not depend on timing.
    "a3c-one-worker": ("a3c", {"env_id": "CartPole-v1", "total_steps": 3_000, "workers": 1,
                               "gae_lambda": 0.95, "anneal_lr": True}),
}


def run(name: str) -> dict:
    """Train run ``name`` and return its episode log and a checksum of its networks."""
    import rlcourse  # noqa: F401  (registers the course's environments)
    from rlcourse.algos.registry import build_config, get_algorithm

    algo, settings = RUNS[name]
    algorithm = get_algorithm(algo)
    env_id = settings["env_id"]
    overrides = {k: v for k, v in settings.items() if k != "env_id"}
    config = build_config(algorithm, env_id, overrides)
    result = algorithm.train()(config, progress=False)
    checkpoint = result.checkpoint()
    tensors = []

    def collect(value):
        if isinstance(value, torch.Tensor):
            tensors.append(value.double().sum().item())
        elif isinstance(value, dict):
            for key in sorted(value):
                collect(value[key])

    collect(checkpoint)
    return {"steps": result.log.steps, "returns": [round(r, 4) for r in result.log.returns],
            "lengths": result.log.lengths, "checksum": sum(tensors)}


def run_pinned(names: list[str]) -> dict[str, dict]:
    """``run`` each of ``names`` in a child process with the kernels held to ``PINNED_ISA``."""
    env = {**os.environ, **PINNED_ISA, "RLCOURSE_QUICK": "0"}
    output = subprocess.run([sys.executable, __file__, "--print", *names], env=env,
                            capture_output=True, text=True, check=True).stdout
    return json.loads(output.splitlines()[-1])


if __name__ == "__main__":
    if sys.argv[1:2] == ["--print"]:  # the child: the ISA is set before torch loads
        assert torch.backends.cpu.get_cpu_capability() == "AVX2", "run with PINNED_ISA"
        print(json.dumps({name: run(name) for name in sys.argv[2:]}))
        sys.exit(0)
    names = sys.argv[1:] or list(RUNS)
    pins = json.loads(PINS.read_text()) if PINS.exists() else {}
    for name, pin in run_pinned(names).items():
        pins[name] = pin
        print(name, len(pin["returns"]), "episodes", pin["checksum"])
    PINS.write_text(json.dumps(pins, indent=1) + "\n")
