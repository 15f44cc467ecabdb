"""TD3's tuned settings (``rlcourse.algos.td3.DEFAULTS``), several of them DDPG's.

Against Stable-Baselines3 with RL Zoo's Pendulum settings: ``benchmarks/td3_vs_sb3.py``.
"""

from rlcourse.hyperparameters import Tuned
from rlcourse.hyperparameters.ddpg import LUNAR_LANDER_CONTINUOUS, PENDULUM, WALKER

TUNED: dict[str, Tuned] = {
    "Pendulum-v1": Tuned(
        settings=PENDULUM,
        command="rlcourse train td3 --env Pendulum-v1 --seed 0 --set actor_hidden_sizes=64,64 "
                "--set critic_hidden_sizes=64,64 --out /tmp/runs/td3-pend64-s0 --no-progress",
        result="-135.55 +- 89.06 over 100 greedy test episodes (evaluation seed 10000), seed 0 (RL "
               "Zoo's TD3 after 20k steps: -151.9)",
        agent="notebooks/agents/td3-Pendulum-v1",
        notes="DDPG's Pendulum settings. [64, 64] networks: RL Zoo's [400, 300] cost 4x the time "
              "per update here and scored the same (seed 0: -133.46 +- 83.62 with [400, 300] over "
              "100 test episodes)."),
    "LunarLanderContinuous-v3": Tuned(
        settings=LUNAR_LANDER_CONTINUOUS,
        command="rlcourse train td3 --env LunarLanderContinuous-v3 --seed 0 --out runs/td3-llc-256 "
                "--set gamma=0.98 --set buffer_size=200000 --set 'actor_hidden_sizes=[256,256]' "
                "--set 'critic_hidden_sizes=[256,256]' --set stop_return=250 --no-progress",
        result="252.01 +- 55.13 (min 44.00, max 300.21) over 100 greedy test episodes "
               "(evaluation seed 10000), seed 0, on the machine that trained it; the standard "
               "deviation 55.14 on another (RL Zoo's TD3: 207.5; the DQN/A3C/DDPG comparison "
               "report's DDPG: -71.41)",
        agent="notebooks/agents/td3-LunarLanderContinuous-v3",
        notes="RL Zoo's settings (gamma 0.98, a memory of 200k, noise 0.1, 300k steps) with "
              "networks of [256, 256] instead of [400, 300], about half the arithmetic per update; "
              "the greedy evaluations every 10k steps keep the best actor and stop at 250. Trained "
              "while a DDPG training shared the 2 cores. The evaluations (20 episodes) climbed "
              "unevenly (243 at 130k, 125 at 160k); the last, 269.7 at 300k, is the actor kept. "
              "Lesson 07, section 7, shows it."),
    "BipedalWalker-v3": Tuned(
        settings={**WALKER, "total_steps": 500_000},
        command="rlcourse train td3 --env BipedalWalker-v3 --seed 0 --out "
                "runs/td3-BipedalWalker-v3-seed0 --no-progress",
        result="273.46 +- 54.25 (min -32.95, max 290.56) over 100 greedy test episodes (evaluation "
               "seed 10000), seed 0 (RL Zoo's TD3, 1M steps with [400, 300] networks: 306; the "
               "DQN/A3C/DDPG comparison report's DDPG: -19.34)",
        agent="notebooks/agents/td3-BipedalWalker-v3",
        notes="The LunarLanderContinuous settings again, for 500k steps instead of RL Zoo's 1M: "
              "with [256, 256] networks an update takes 7 to 13 ms on one core "
              "(benchmarks/ddpg_speed.py, two machines), so 1M would not fit in 2 hours. The "
              "shipped run was stopped by Ctrl-C at 261,499 steps on a shared machine; its "
              "evaluations peaked at 284.1 at 220k, the actor kept, and fell to 129.5 by 260k. "
              "Nothing here depends on total_steps, so --total-steps 260000 trains it again."),
    "BipedalWalkerHardcore-v3": Tuned(
        settings={**WALKER, "total_steps": 1_000_000},
        command="rlcourse train td3 --env BipedalWalkerHardcore-v3 --seed 0 --out "
                "runs/td3-BipedalWalkerHardcore-v3-seed0 --no-progress",
        result="-13.00 +- 11.42 (max -4.74) over 100 greedy test episodes (evaluation seed 10000), "
               "seed 0: it stands rather than walks (the DQN/A3C/DDPG comparison report's DDPG: "
               "-25.61, its DQN: 72.13)",
        agent="notebooks/agents/td3-BipedalWalkerHardcore-v3",
        notes="The BipedalWalker settings on the hardcore course (stumps, pits and stairs; 2,000 "
              "steps before the time limit truncates). A budget of 1M steps is more than 2 hours "
              "here: the evaluations keep the best actor when Ctrl-C stops the run. The shipped "
              "run was stopped at 388,059 steps on one core while the other was busy; its "
              "evaluations rose from about -140 to -15.0 (280k), -14.0 (300k) and -9.1 (320k, the "
              "actor kept), then fell to about -100 (340k to 380k), the score of a walker that "
              "falls. The kept actor never falls in the first 10 test episodes, and its hull moves "
              "1.2 to 1.6 units of the roughly 84 from start to finish before the time limit: "
              "standing costs only the torque penalty and the hull's tilt, while a fall costs 100. "
              "Beating the report's DDPG this way says more about how badly falling is punished "
              "than about walking."),
}
