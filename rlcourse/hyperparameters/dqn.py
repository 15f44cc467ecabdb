"""DQN's tuned settings (``rlcourse.algos.dqn.DEFAULTS``), measured on a 2-core CPU.

Against Stable-Baselines3 with RL Zoo's settings: ``benchmarks/dqn_vs_sb3.py``.
"""

from rlcourse.hyperparameters import Tuned

LUNAR_LANDER: dict = {"total_steps": 500_000, "num_envs": 4, "learning_rate": 5e-4,
                      "batch_size": 128, "buffer_size": 200_000,
                      "learning_starts": 10_000, "train_freq": 4, "gradient_steps": 1,
                      "target_update_interval": 1_000, "exploration_fraction": 0.1,
                      "exploration_final_eps": 0.02, "hidden_sizes": [256, 256],
                      "double": True, "n_step": 3, "anneal_lr": True}
"""Double DQN with 3-step targets; the discrete walkers start from these."""

DISCRETE_WALKER: dict = {**LUNAR_LANDER, "total_steps": 1_500_000,
                         "buffer_size": 500_000, "eval_interval": 100_000,
                         "eval_episodes": 30}
"""LunarLander's settings with a larger memory over 1.5M steps, keeping the best of 15
greedy evaluations of 30 episodes."""

TUNED: dict[str, Tuned] = {
    "CartPole-v1": Tuned(
        settings={"total_steps": 50_000, "num_envs": 4, "learning_rate": 1e-3,
                  "batch_size": 64, "buffer_size": 50_000, "learning_starts": 1_000,
                  "train_freq": 2, "gradient_steps": 1, "tau": 0.01,
                  "exploration_fraction": 0.2, "exploration_final_eps": 0.02,
                  "hidden_sizes": [256, 256], "double": True, "n_step": 3,
                  "anneal_lr": True, "eval_interval": 5_000, "eval_episodes": 20,
                  "stop_return": 500.0},
        command="rlcourse train dqn --env CartPole-v1 --seed 0 --out "
                "notebooks/agents/dqn-CartPole-v1",
        result="500.0 +- 0.0 over 100 greedy test episodes (evaluation seed 10000) for each of "
               "seeds 0-4",
        agent="notebooks/agents/dqn-CartPole-v1",
        notes="Each seed keeps the best of its greedy evaluations every 5k steps: without that, "
              "seed 3's last network scores 374. Hard target copies (target_update_interval 500 "
              "instead of Polyak averaging) solved only 2 of seeds 0-2. stop_return came into "
              "these settings after the shipped agent was trained: it ends a run at its first "
              "evaluation of 500, and since the earliest of tied evaluations is kept anyway, it "
              "returns the same network sooner."),
    "LunarLander-v3": Tuned(
        settings=LUNAR_LANDER,
        command="rlcourse train dqn --env LunarLander-v3 --seed 0 --out "
                "notebooks/agents/dqn-LunarLander-v3",
        result="260.15 +- 48.46 (max 303.70) over 100 greedy test episodes (evaluation seed "
               "10000), seed 0, on the machine that trained it; 260.05 +- 48.39 on the one that "
               "measured Table 1 (the DQN/A3C/DDPG comparison report's DQN: 51.57)",
        agent="notebooks/agents/dqn-LunarLander-v3",
        notes="93 of the 100 test episodes score 200 or more. At evaluation seed 0 the same agent "
              "scores 250.02 +- 62.85 (max 310.82). The two machines' tests differ because the "
              "same network acts differently in a few borderline states on a CPU that rounds "
              "differently, and one different action changes the rest of an episode. The run has "
              "no greedy evaluations: it keeps its last network. Lesson 09's sweep ran the same "
              "settings for seed 0 on another machine and got 149.03: floating-point rounding "
              "differs between CPUs, and training amplifies it."),
    "rlcourse/FlappyBirdVector-v0": Tuned(
        settings={"total_steps": 500_000, "num_envs": 4,
                  "learning_rate": 1e-3, "batch_size": 128,
                  "buffer_size": 100_000, "learning_starts": 5_000,
                  "train_freq": 4, "target_update_interval": 1_000,
                  "exploration_fraction": 0.05,
                  "exploration_initial_eps": 0.1,
                  "exploration_final_eps": 0.0, "hidden_sizes": [128, 128],
                  "double": True, "n_step": 3, "anneal_lr": True,
                  "eval_interval": 25_000, "eval_episodes": 20},
        command="rlcourse train dqn --env rlcourse/FlappyBirdVector-v0 --seed 0 --out "
                "notebooks/agents/dqn-FlappyBirdVector-v0",
        result="131.62 +- 106.51 pipes passed (max 264) over 100 greedy test episodes (evaluation "
               "seed 10000), seed 0; seed 1 99.42, seed 2 153.78 (the DQN/A3C/DDPG comparison "
               "report's DQN, from pixels: 109.54)",
        agent="notebooks/agents/dqn-FlappyBirdVector-v0",
        notes="The game's 12 features. The greedy policy peaks and falls again during training, so "
              "the best of 20 evaluations is kept. An episode is capped at 10,000 frames, about "
              "264 pipes."),
    "rlcourse/FlappyBirdPixels-v0": Tuned(
        settings={"total_steps": 300_000, "num_envs": 1,
                  "learning_rate": 2.5e-4, "batch_size": 32,
                  "buffer_size": 50_000, "learning_starts": 5_000,
                  "train_freq": 4, "target_update_interval": 1_000,
                  "exploration_fraction": 0.1,
                  "exploration_initial_eps": 0.1,
                  "exploration_final_eps": 0.0, "double": True,
                  "anneal_lr": True, "eval_interval": 30_000,
                  "eval_episodes": 5},
        command="rlcourse train dqn --env rlcourse/FlappyBirdPixels-v0 --seed 0 --out "
                "notebooks/agents/dqn-FlappyBirdPixels-v0",
        result="the first stage: 60.75 +- 58.31 pipes over 100 greedy test episodes (evaluation "
               "seed 10000), seed 0; the second stage, trained from it: 156.13 +- 94.27 (max 264; "
               "the DQN/A3C/DDPG comparison report's DQN: 109.54)",
        agent="notebooks/agents/dqn-FlappyBirdPixels-v0-stage1",
        notes="The first stage of the shipped pixel agent: 300k steps in 113 minutes on one core "
              "of a 2-core CPU that was doing other work too, its 10 greedy evaluations included; "
              "the best of them came at 120k steps. Its folder was renamed after training, so its "
              "command's --out names the second stage's. 50k frames of replay take 350 MB. The "
              "second stage (notebooks/agents/dqn-FlappyBirdPixels-v0, its command in its "
              "config.json) starts from it with a smaller step, a larger memory and almost no "
              "exploration; it took 56 minutes beside another training, and its evaluations of 10 "
              "episodes scored 345, 384, 223, 396 and 720, the last kept. With a step of 5e-5 "
              "(stopped at 66k steps) the second stage's evaluations peaked higher, at 40k (892 "
              "against 720), but that run did not finish. The agent learned from 400k frames in "
              "all; the report trained for about 9,000 episodes. Its 100 test episodes take 51 "
              "minutes on one core. This first stage's network is not shipped (the 40 MB budget "
              "of notebooks/agents/; its config.json, logs and curve are); `rlcourse reproduce "
              "comparison-table-1 --train` retrains both stages in order."),
    "rlcourse/BipedalWalkerDiscrete-v0": Tuned(
        settings=DISCRETE_WALKER,
        command="rlcourse train dqn --env rlcourse/BipedalWalkerDiscrete-v0 --seed 0 --total-steps "
                "1500000 --set num_envs=4 --set learning_rate=5e-4 --set batch_size=128 --set "
                "buffer_size=500000 --set learning_starts=10000 --set train_freq=4 --set "
                "target_update_interval=1000 --set exploration_fraction=0.1 --set "
                "exploration_final_eps=0.02 --set 'hidden_sizes=[256,256]' --set double=true --set "
                "n_step=3 --set anneal_lr=true --set eval_interval=100000 --set eval_episodes=30 "
                "--out runs/dqn-bwd-s0 --no-progress",
        result="277.65 +- 71.62 (min -113.44, max 300.97) over 100 greedy test episodes "
               "(evaluation seed 10000), seed 0 (the DQN/A3C/DDPG comparison report's DQN: 184.08)",
        agent="notebooks/agents/dqn-BipedalWalkerDiscrete-v0",
        notes="The comparison report's discrete walker: 81 actions, 4 stacked observations. The "
              "shipped run spells these settings out with --set. The network kept is step 200k's "
              "(279.2 in its evaluation); the evaluations after it scored 7 to 242, so keeping the "
              "best is what makes this agent. 94 of the 100 test episodes score above 250 and 4 "
              "end below zero (median 294.57)."),
    "rlcourse/BipedalWalkerHardcoreDiscrete-v0": Tuned(
        settings={**DISCRETE_WALKER, "total_steps": 2_000_000},
        command="rlcourse train dqn --env rlcourse/BipedalWalkerHardcoreDiscrete-v0 --seed 0 "
                "--total-steps 2000000 --out runs/dqn-bwhd2M-s0 --no-progress",
        result="14.84 +- 115.26 (min -151.51, max 296.63, median -25.06) over 100 greedy test "
               "episodes (evaluation seed 10000), seed 0, below the DQN/A3C/DDPG comparison "
               "report's DQN (72.13)",
        agent="notebooks/agents/dqn-BipedalWalkerHardcoreDiscrete-v0",
        notes="The discrete walker's settings on the hardcore course, over 2M steps, on one core "
              "while the other trained DDPG. The best evaluation came at 1.6M steps (44.0) and the "
              "last four scored 24 to 35. 10 of the 100 test episodes cross the whole course "
              "(above 250), 42 end above zero and 29 below -50. Over 1M steps the same settings "
              "scored -5.99; over 3M, -2.30 (5,693 s; the network kept, from 2.7M steps, had the "
              "best evaluation, 45.7). A second stage from the shipped agent, as for the pixel "
              "agent (init_from it, a step of 1e-4 annealed over 1.5M steps, exploration held at "
              "0.02, evaluations of 100 episodes every 100k; 2,141 s), did not learn further: its "
              "evaluations stayed between -26.5 and 27.0, and the network it kept (step 500k's) "
              "tests 5.74."),
}
