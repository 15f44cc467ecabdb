"""REINFORCE's tuned settings (``rlcourse.algos.reinforce.DEFAULTS``).

Measured with ``benchmarks/reinforce_cartpole.py``, which also times the course's batched
trainer against the lecture's per-step version.
"""

from rlcourse.hyperparameters import Tuned

TUNED: dict[str, Tuned] = {
    "CartPole-v1": Tuned(
        settings={"total_steps": 300_000, "episodes_per_batch": 16, "alpha": 0.01,
                  "baseline": True, "alpha_w": 0.01, "normalize_advantages": True,
                  "anneal_alpha": True, "hidden_sizes": [32]},
        command="rlcourse train reinforce --env CartPole-v1 --seed 0 --out "
                "notebooks/agents/comparison-CartPole-v1/reinforce-seed0 --no-progress",
        result="500.0 +- 0.0 (min 500, max 500) over 100 greedy test episodes (evaluation seed 0), "
               "seed 0",
        agent="notebooks/agents/comparison-CartPole-v1/reinforce-seed0",
        notes="A categorical policy with 32 tanh units and a learned baseline. The run shown is "
              "seed 0 of lesson 09's CartPole sweep. The learning test (tests/test_reinforce.py) "
              "asserts at least 475 for seed 0 on evaluation seeds it never trained on."),
    "rlcourse/ShortCorridor-v0": Tuned(
        settings={"total_steps": 20_000, "episodes_per_batch": 1,
                  "gamma": 1.0, "alpha": 2.0**-12, "optimizer": "sgd",
                  "hidden_sizes": []},
        command="rlcourse train reinforce --env rlcourse/ShortCorridor-v0 --seed 0",
        result="not measured with the command line",
        agent=None,
        notes="Sutton & Barto's Example 13.1: one undiscounted episode per update, plain SGD with "
              "the step of Figure 13.1's fastest curve and no hidden layer. The figures themselves "
              "are reproduced by `rlcourse reproduce sutton-barto-13.1` and `sutton-barto-13.2`, "
              "with a loop of their own."),
    "rlcourse/ContinuousCartPole-v0": Tuned(
        settings={"total_steps": 300_000, "episodes_per_batch": 16,
                  "alpha": 0.01, "baseline": True, "alpha_w": 0.01,
                  "normalize_advantages": True, "anneal_alpha": True,
                  "hidden_sizes": [32], "init_log_std": -0.5},
        command="rlcourse train reinforce --env rlcourse/ContinuousCartPole-v0 --seed 0 --out "
                "notebooks/agents/comparison-ContinuousCartPole-v0/reinforce-seed0 --no-progress",
        result="500.0 +- 0.0 (min 500, max 500) over 100 greedy test episodes (evaluation seed 0), "
               "seed 0",
        agent="notebooks/agents/comparison-ContinuousCartPole-v0/reinforce-seed0",
        notes="CartPole's settings for a Gaussian policy (32 tanh units, a learned baseline), its "
              "log-std starting at -0.5. The run shown is seed 0 of lesson 09's ContinuousCartPole "
              "sweep."),
}
