"""PPO's tuned settings (``rlcourse.algos.ppo.DEFAULTS``), measured on a 2-core CPU.

Against Stable-Baselines3 with RL Zoo's settings: ``benchmarks/ppo_vs_sb3.py``.
"""

from rlcourse.hyperparameters import Tuned

LUNAR_LANDER: dict = {"total_steps": 1_000_000, "num_envs": 16, "n_steps": 1024,
                      "batch_size": 64, "n_epochs": 4, "gamma": 0.999, "gae_lambda": 0.98,
                      "ent_coef": 0.01, "eval_interval": 50_000, "eval_episodes": 30}
"""RL Zoo's LunarLander settings, the same for the discrete and the continuous lander."""

TUNED: dict[str, Tuned] = {
    "CartPole-v1": Tuned(
        settings={"total_steps": 100_000, "num_envs": 8, "n_steps": 32, "batch_size": 256,
                  "n_epochs": 20, "gamma": 0.98, "gae_lambda": 0.8, "learning_rate": 1e-3,
                  "anneal_lr": True, "eval_interval": 5_000, "eval_episodes": 20,
                  "stop_return": 500.0},
        command="rlcourse train ppo --env CartPole-v1 --seed 0 --out "
                "notebooks/agents/comparison-CartPole-v1/ppo-seed0 --no-progress",
        result="500.0 +- 0.0 over 100 greedy test episodes (evaluation seed 10000) for each of "
               "seeds 0-4, after 15k-30k steps (6-17 s)",
        agent="notebooks/agents/comparison-CartPole-v1/ppo-seed0",
        notes="RL Zoo's CartPole settings. The run shown is seed 0 of lesson 09's CartPole sweep."),
    "LunarLander-v3": Tuned(
        settings=LUNAR_LANDER,
        command="rlcourse train ppo --env LunarLander-v3 --seed 0 --out /tmp/runs/ppo-ll-s0 "
                "--no-progress",
        result="265.12 +- 20.29 (min 223.99, max 303.89) over 100 greedy test episodes (evaluation "
               "seed 10000), seed 0 (RL Zoo's PPO, 1M steps: 242.1)",
        agent="notebooks/agents/ppo-LunarLander-v3",
        notes="Lesson 09's sweep ran the same command for seed 0 on another machine and got "
              "224.50: floating-point rounding differs between CPUs, and training amplifies it."),
    "LunarLanderContinuous-v3": Tuned(
        settings=LUNAR_LANDER,
        command="rlcourse train ppo --env LunarLanderContinuous-v3 --seed 0 --out "
                "/tmp/runs/ppo-llc-s0 --no-progress",
        result="275.63 +- 27.76 (min 67.49, max 314.96) over 100 greedy test episodes (evaluation "
               "seed 10000), seed 0, on the machine that trained it; 275.62 on another (RL Zoo's "
               "PPO: 270.9)",
        agent="notebooks/agents/ppo-LunarLanderContinuous-v3",
        notes="The discrete lander's settings. Lesson 09's sweep ran the same command for seed 0 "
              "on another machine and got 238.80."),
    "rlcourse/LapRacetrack-v0": Tuned(
        settings={"total_steps": 300_000, "num_envs": 4, "n_steps": 512,
                  "batch_size": 256, "n_epochs": 10, "gamma": 0.95,
                  "gae_lambda": 0.95, "learning_rate": 5e-4, "anneal_lr": True,
                  "ent_coef": 0.01, "hidden_sizes": [256, 256],
                  "value_hidden_sizes": [256, 256], "init_log_std": -0.5,
                  "eval_interval": 20_000, "eval_episodes": 20},
        command="rlcourse train ppo --env rlcourse/LapRacetrack-v0 --total-steps 300000 --set "
                "learning_rate=5e-4 --set anneal_lr=true --set n_steps=512 --set batch_size=256 "
                "--set eval_episodes=20 --no-progress --seed 0 --set gamma=0.95 --set "
                "ent_coef=0.01 --out notebooks/agents/ppo-LapRacetrack-v0",
        result="the first stage: 152.2 / 125.6 / 83.7 with 0 / 3 / 8 other vehicles over 100 "
               "test episodes each, seed 0; the third stage, the agent shipped: 156.3 / 137.5 / "
               "101.9 (the racetrack paper's PPO: 152 / 126 / 72)",
        agent="notebooks/agents/ppo-LapRacetrack-v0-stage1",
        notes="The racetrack paper's environment, trained with 3 other vehicles as the paper did, "
              "in three stages. The first (this command) uses its PPO's settings (its "
              "config/params.yaml: gamma 0.9, a learning rate of 5e-4 decayed, 2,048-step "
              "rollouts, batches of 256, 10 epochs, entropy 0.001, two layers of 256, log-std "
              "-0.5), 4 environments in worker processes, with two of them changed, gamma 0.95 "
              "and entropy 0.01, and 300k steps; it took 807 s, with lighter work on the machine. "
              "It was chosen among six runs by 100 greedy episodes with 3 and with 8 other "
              "vehicles seeded 1,100,000 + i (evaluation seeds, apart from the test's): the "
              "paper's settings for 600k steps 121.93 and 72.92; gamma 0.95 with entropy 0.01, "
              "300k steps, seeds 0 / 1 / 2: 129.06 and 82.88 / 111.31 and 57.88 / 110.51 and "
              "66.36; the paper's settings trained with 8 other vehicles, 300k steps: 122.12 and "
              "83.39; gamma 0.99, stopped at 140k steps (its 20-episode evaluations 78 to 90): "
              "89.54 and 40.63. A seed 3 of the chosen settings was stopped at 300k with "
              "20-episode evaluations of 78 to 99 and not evaluated further. The first stage "
              "tested level with the paper with 3 vehicles (125.6 against 126, interval "
              "[118.1, 132.8]). Two more stages each started from the network the one before "
              "kept and trained 200k steps with a smaller step annealed to 0, keeping the best "
              "of 50-episode evaluations: notebooks/agents/ppo-LapRacetrack-v0-stage2 (seed 5, a "
              "step of 1e-4, 664 s) and notebooks/agents/ppo-LapRacetrack-v0 (seed 6, 5e-5, 599 "
              "s), each alone on the machine. On the selection episodes they scored 135.97 and "
              "99.83, then 142.22 and 103.37, and the third was chosen before its test was run. "
              "This command's --out names the folder the first stage was shipped in before it "
              "was renamed -stage1; the later stages' commands, in their config.json, ran with "
              "--out in a scratch folder and init_from naming the folders of that time, and are "
              "recorded with the folders they are shipped in. The first and second "
              "stages' networks are not shipped (the 40 MB budget of notebooks/agents/; their "
              "config.json, logs and curves are); `rlcourse reproduce racetrack-table-iv "
              "--train` retrains the three stages in order."),
}
