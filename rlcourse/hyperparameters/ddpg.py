"""DDPG's tuned settings (``rlcourse.algos.ddpg.DEFAULTS``), and the settings TD3 shares.

TD3 (``rlcourse/hyperparameters/td3.py``) is DDPG with its three fixes switched on; the
settings both use are defined here. Speed of an update and of training:
``benchmarks/ddpg_speed.py``.
"""

from rlcourse.hyperparameters import Tuned

PENDULUM: dict = {"total_steps": 20_000, "learning_starts": 1_000, "buffer_size": 200_000,
                  "actor_hidden_sizes": [64, 64], "critic_hidden_sizes": [64, 64],
                  "eval_interval": 2_000, "eval_episodes": 10}
"""DDPG's and TD3's Pendulum settings: RL Zoo's budget with [64, 64] networks."""

LUNAR_LANDER_CONTINUOUS: dict = {"total_steps": 300_000, "learning_starts": 10_000,
                                 "gamma": 0.98, "buffer_size": 200_000,
                                 "actor_hidden_sizes": [256, 256],
                                 "critic_hidden_sizes": [256, 256], "eval_interval": 10_000,
                                 "eval_episodes": 20, "stop_return": 250.0}
"""TD3's LunarLanderContinuous settings: RL Zoo's, with [256, 256] networks."""

WALKER: dict = {"learning_starts": 10_000, "gamma": 0.98, "buffer_size": 200_000,
                "actor_hidden_sizes": [256, 256], "critic_hidden_sizes": [256, 256],
                "eval_interval": 20_000, "eval_episodes": 10, "stop_return": 300.0}
"""The BipedalWalker settings, tuned with TD3: LunarLanderContinuous's, evaluated every 20k
steps on 10 episodes (a walker's episode is up to 1,600 steps long, 2,000 on the hardcore
course); each walker's budget is added where it is used."""

TUNED: dict[str, Tuned] = {
    "Pendulum-v1": Tuned(
        settings=PENDULUM,
        command="rlcourse train ddpg --env Pendulum-v1 --seed 0 --out /tmp/runs/ddpg-pend-s0 "
                "--no-progress",
        result="-132.55 +- 84.02 over 100 greedy test episodes (evaluation seed 10000), seed 0 (RL "
               "Zoo's DDPG after 20k steps: -152.1)",
        agent="notebooks/agents/ddpg-Pendulum-v1",
        notes="[64, 64] networks: RL Zoo's [400, 300] cost 4x the time per update here and scored "
              "the same (TD3 seed 0: -133.46 with [400, 300], -135.55 with [64, 64] over 100 test "
              "episodes)."),
    "LunarLanderContinuous-v3": Tuned(
        settings={**LUNAR_LANDER_CONTINUOUS, "actor_learning_rate": 1e-4,
                  "eval_interval": 5_000, "eval_episodes": 100},
        command="rlcourse train ddpg --env LunarLanderContinuous-v3 --seed 0 --out "
                "runs/ddpg-llc-s0-e100 --set eval_interval=5000 --set eval_episodes=100 "
                "--no-progress",
        result="230.97 +- 90.71 (min -222.66, max 302.71) over 100 greedy test episodes "
               "(evaluation seed 10000), seed 0; seeds 1-4 (lesson 09's sweep): 195.33, 233.75, "
               "248.39, 125.80 (RL Zoo's DDPG: 230.2; the DQN/A3C/DDPG comparison report's DDPG: "
               "-71.41)",
        agent="notebooks/agents/ddpg-LunarLanderContinuous-v3",
        notes="TD3's settings without its three fixes, with the actor's step 10x smaller than the "
              "critic's, as in Lillicrap et al. (1e-4 and 1e-3), and the actor kept by 100 "
              "evaluation episodes every 5k steps. DDPG's greedy score swings by 100 and more "
              "between evaluations (54 to 215 after the best, 236.1 at 205k), and 20 episodes "
              "every 10k steps, the earlier setting, picked the actor of step 210k, which scored "
              "160.15 +- 143.08 over the 100 test episodes, from the very same run (evaluations "
              "draw no training randomness). The shipped run took 6,171 s on one core while other "
              "jobs shared the machine. With TD3's equal steps seed 0 scored 126.36 (20-episode "
              "selection; that run is not shipped). Over five seeds DDPG and TD3 cannot be told "
              "apart on this lander (lesson 09)."),
    "BipedalWalker-v3": Tuned(
        settings={**WALKER, "total_steps": 300_000, "actor_learning_rate": 1e-4},
        command="rlcourse train ddpg --env BipedalWalker-v3 --seed 1 --total-steps 300000 --set "
                "actor_learning_rate=1e-4 --out runs/ddpg-bw-lr4-s1-300k --no-progress",
        result="74.97 +- 117.16 (min -102.89, max 264.80) over 100 greedy test episodes "
               "(evaluation seed 10000), seed 1 (the DQN/A3C/DDPG comparison report's DDPG: "
               "-19.34)",
        agent="notebooks/agents/ddpg-BipedalWalker-v3",
        notes="TD3's walker settings without its three fixes, with the actor's step ten times "
              "smaller than the critic's (Lillicrap et al.'s 1e-4 and 1e-3, as on "
              "LunarLanderContinuous). The shipped run took its whole budget on one core while the "
              "other trained the racetrack agents, and kept the actor of step 260k (evaluation "
              "122.9). Its evaluations stood between -128 and -104 for 100k steps, then swung "
              "between -164 and 123 to the end. Its test episodes split: 12 of the 100 score above "
              "250 (the whole course), 63 above 0, 10 below -50; median 40.05. Seed 0 with the "
              "same settings had not learnt by 129k steps (-100 to -145, stopped there). With "
              "TD3's equal steps (1e-3), seed 0 kept an actor of step 120k that scored -82.03; TD3 "
              "walked by 160k."),
    "BipedalWalkerHardcore-v3": Tuned(
        settings={**WALKER, "total_steps": 1_000_000},
        command="rlcourse train ddpg --env BipedalWalkerHardcore-v3 --seed 0 --total-steps 360000 "
                "--set actor_learning_rate=1e-4 --set "
                "init_from=notebooks/agents/ddpg-BipedalWalker-v3 --set critic_warmup_steps=20000 "
                "--out runs/ddpg_hc --no-progress",
        result="-87.42 +- 19.39 (min -172.90, max -34.70) over 100 greedy test episodes "
               "(evaluation seed 10000), the shipped curriculum; it falls, below the DQN/A3C/DDPG "
               "comparison report's DDPG (-25.61)",
        agent="notebooks/agents/ddpg-BipedalWalkerHardcore-v3",
        notes="Every run tried falls. Seed 0 with these settings and 20 evaluation episodes, "
              "stopped at 464k steps (about 6,640 s on one core), kept the actor of step 200k: "
              "-94.13 over 100 test episodes. With actor_learning_rate=1e-4, seeds 1 and 2 "
              "(stopped at 315k and 298k steps, 3,864 and 3,681 s, side by side on one core each) "
              "kept actors that test -91.66 and -104.20; their evaluations stayed between -86 and "
              "-218. The shipped agent is a curriculum (its command overrides these settings) that "
              "did no better than its start: from the plain walker's actor, which itself scores "
              "-78.74 over the 100 hardcore test episodes, no evaluation rose much above it (-84.5 "
              "at 20k; the best, -83.0 at 160k, is the actor kept). TD3 with these settings learnt "
              "to stand by 280k steps."),
    "rlcourse/LapRacetrack-v0": Tuned(
        settings={"total_steps": 100_000, "learning_starts": 2_000,
                  "gamma": 0.9, "actor_learning_rate": 1e-4, "batch_size": 64,
                  "buffer_size": 100_000, "actor_hidden_sizes": [256, 256],
                  "critic_hidden_sizes": [256, 256], "eval_interval": 5_000,
                  "eval_episodes": 10},
        command="rlcourse train ddpg --env rlcourse/LapRacetrack-v0 --seed 0 --total-steps 100000 "
                "--set gamma=0.9 --set actor_learning_rate=1e-4 --set batch_size=64 --set "
                "learning_starts=2000 --set buffer_size=100000 --set actor_hidden_sizes=256,256 "
                "--set critic_hidden_sizes=256,256 --set eval_interval=5000 --set eval_episodes=10 "
                "--out runs/ddpg-rt-a --no-progress",
        result="156.6 / 141.9 / 105.0 with 0 / 3 / 8 other vehicles over 100 test episodes each, "
               "seed 0 (the racetrack paper's DDPG: 142 / 38 / 38)",
        agent="notebooks/agents/ddpg-LapRacetrack-v0",
        notes="The racetrack paper's environment, trained with 3 other vehicles as the paper did: "
              "its DDPG's two layers of 256 and minibatches of 64, with the discount its PPO used "
              "(0.9; lesson 08's PPO plateaued lower with 0.99) and Lillicrap et al.'s steps (1e-4 "
              "actor, 1e-3 critic). Trained on one core; the last evaluation, 151.7, was the best. "
              "With a seventh of the steps of PPO's three stages (700k) it scores as high in "
              "traffic (141.9 and 105.0 against PPO's 137.5 and 101.9, each inside the other's "
              "interval); these are one seed each, not a measured ranking."),
}
