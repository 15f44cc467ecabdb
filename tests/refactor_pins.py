"""The runs that pin the algorithm layer: fixed seeds, small budgets, every code path.

``python tests/refactor_pins.py`` writes the pins of this machine's CPU kind; it was first run on
the code before the shared trainer pieces were split out of ``dqn.py``, and
``tests/test_refactor_pins.py`` checks that the code still produces the same numbers.

The numbers depend on the CPU: torch picks its kernels by the instruction set
(``torch.backends.cpu.get_cpu_capability()``), and AVX2 and AVX-512 kernels round sums
differently, which changes a DQN run after a few hundred updates. ``refactor_pins.json`` was
written before the refactor on the AVX-512 machines this project ran on then;
``refactor_pins_AVX2.json`` on an AVX2 machine, after it (its REINFORCE runs and the dueling
DQN run agree with the first file's within the test's tolerances; the three other DQN runs do
not).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import torch

DATA = Path(__file__).parent / "data"
PINS_BY_CPU = {"AVX2": DATA / "refactor_pins_AVX2.json"}


def pins_path(capability: str | None = None) -> Path:
    """The pins of a CPU kind (this machine's by default)."""
    capability = capability or torch.backends.cpu.get_cpu_capability()
    return PINS_BY_CPU.get(capability, DATA / "refactor_pins.json")


PINS = pins_path()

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


if __name__ == "__main__":
    names = sys.argv[1:] or list(RUNS)
    pins = json.loads(PINS.read_text()) if PINS.exists() else {}
    for name in names:
        pins[name] = run(name)
        print(name, len(pins[name]["returns"]), "episodes", pins[name]["checksum"])
    PINS.write_text(json.dumps(pins, indent=1) + "\n")
