"""A3C's tuned settings (``rlcourse.algos.a3c.DEFAULTS``), measured on a 2-core CPU.

A3C's greedy evaluations play a frozen copy of the shared network, and that copy is what is
kept (the workers go on writing into the shared one while an evaluation plays). The Flappy Bird
agent, the discrete walker and the hardcore walker were kept that way, the other shipped agents
before the fix.
"""

from rlcourse.hyperparameters import Tuned

LUNAR_LANDER: dict = {
    "total_steps": 3_000_000, "t_max": 32, "learning_rate": 2e-4, "optimizer": "adam",
    "gae_lambda": 0.95, "ent_coef": 0.001, "max_grad_norm": 0.5, "eval_interval": 50_000,
    "eval_episodes": 20}
"""t_max 32, shared Adam 2e-4, GAE 0.95, entropy 0.001; the walkers and Flappy Bird start
from these."""

DISCRETE_WALKER: dict = {**LUNAR_LANDER, "total_steps": 4_500_000,
                         "ent_coef": 0.01, "eval_interval": 100_000}
"""LunarLander's settings with ten times the entropy bonus."""

HARDCORE_WALKER: dict = {**DISCRETE_WALKER, "total_steps": 7_000_000,
                         "workers": 1, "learning_rate": 3e-4, "anneal_lr": True,
                         "init_from": "notebooks/agents/a3c-BipedalWalkerDiscrete-v0",
                         "eval_interval": 300_000, "eval_episodes": 50}
"""The discrete walker's, as a curriculum from its agent, with one worker and an annealed
step."""

TUNED: dict[str, Tuned] = {
    "CartPole-v1": Tuned(
        settings={"total_steps": 300_000, "t_max": 8, "learning_rate": 1e-3,
                  "optimizer": "adam", "ent_coef": 0.0, "gae_lambda": 0.95,
                  "eval_interval": 10_000, "eval_episodes": 20, "stop_return": 500.0},
        command="rlcourse train a3c --env CartPole-v1 --seed 0 --out "
                "notebooks/agents/comparison-CartPole-v1/a3c-seed0 --no-progress --workers 2",
        result="500.0 +- 0.0 over 100 greedy test episodes (evaluation seed 10000) for each of "
               "seeds 0-4, with 2 worker processes",
        agent="notebooks/agents/comparison-CartPole-v1/a3c-seed0",
        notes="The run shown is seed 0 of lesson 09's CartPole sweep. The seeds solved after "
              "9.6k-30k steps (5-18 s with 2 worker processes, measured while other trainings "
              "shared the 2 cores)."),
    "LunarLander-v3": Tuned(
        settings=LUNAR_LANDER,
        command="rlcourse train a3c --env LunarLander-v3 --workers 2 --seed 0 --total-steps "
                "3000000 --set t_max=32 --set learning_rate=2e-4 --set optimizer=adam --set "
                "gae_lambda=0.95 --set ent_coef=0.001 --set max_grad_norm=0.5 --set "
                "eval_interval=50000 --set eval_episodes=20 --out /tmp/runs/a3c-ll-s0 "
                "--no-progress",
        result="209.42 +- 67.93 (min -14.26, max 280.70) over 100 greedy test episodes (evaluation "
               "seed 10000), seed 0, 2 workers (the DQN/A3C/DDPG comparison report's A3C: -18.23)",
        agent="notebooks/agents/a3c-LunarLander-v3",
        notes="The greedy score peaked at 550k steps (170.7 over 20 evaluation episodes), about 5 "
              "minutes in, and then fell away for good, so the evaluations every 50k steps pick "
              "the network to keep."),
    "rlcourse/BipedalWalkerDiscrete-v0": Tuned(
        settings=DISCRETE_WALKER,
        command="rlcourse train a3c --env rlcourse/BipedalWalkerDiscrete-v0 --workers 2 --seed 0 "
                "--total-steps 4500000 --set t_max=32 --set learning_rate=2e-4 --set "
                "optimizer=adam --set gae_lambda=0.95 --set ent_coef=0.01 --set max_grad_norm=0.5 "
                "--set eval_interval=100000 --set eval_episodes=20 --out runs/bwd45 --no-progress",
        result="194.70 +- 136.19 (min -60.46, max 319.68) over 100 greedy test episodes "
               "(evaluation seed 10000), seed 0, 2 workers, above the DQN/A3C/DDPG comparison "
               "report's A3C (185.33) by less than the standard error of a 100-episode mean (about "
               "14)",
        agent="notebooks/agents/a3c-BipedalWalkerDiscrete-v0",
        notes="The comparison report's setup: 81 discrete actions, 3 levels per torque, the last 4 "
              "observations stacked. Ten times LunarLander's entropy bonus keeps the 81-way "
              "softmax trying actions through the first million steps, in which every greedy "
              "policy falls or stands still. The evaluations are noisy (20 episodes; -110 to 149 "
              "between 1.3M and 4M steps); the network kept, step 4.1M's (217), walks the whole "
              "course in half its test episodes (52 score above 300, 11 end below zero). A "
              "10M-step run kept the old way, before evaluations played a frozen copy of the "
              "shared network, tested 91.43 (its kept evaluation 177.9). One worker with the step "
              "annealed to 0 over 4.5M steps did worse (best evaluation 109.8)."),
    "rlcourse/BipedalWalkerHardcoreDiscrete-v0": Tuned(
        settings=HARDCORE_WALKER,
        command="rlcourse train a3c --env rlcourse/BipedalWalkerHardcoreDiscrete-v0 --workers 1 "
                "--seed 0 --total-steps 7000000 --set "
                "init_from=notebooks/agents/a3c-BipedalWalkerDiscrete-v0 --set t_max=32 --set "
                "learning_rate=3e-4 --set anneal_lr=true --set optimizer=adam --set "
                "gae_lambda=0.95 --set ent_coef=0.01 --set max_grad_norm=0.5 --set "
                "eval_interval=300000 --set eval_episodes=50 --out runs/a3c_hc1w --no-progress",
        result="-4.75 +- 82.95 (min -114.53, max 308.88, median -36.34) over 100 greedy test "
               "episodes (evaluation seed 10000), seed 0, one worker, below the DQN/A3C/DDPG "
               "comparison report's A3C (24.47), above its DDPG (-25.61)",
        agent="notebooks/agents/a3c-BipedalWalkerHardcoreDiscrete-v0",
        notes="A curriculum: the run starts from the discrete walker's agent (init_from), which "
              "walks the plain course but mostly falls on this one (-67.15 +- 28.88 over the same "
              "100 hardcore test episodes, max 88.32). Trained on one core while DDPG trained on "
              "the other. A step of 3e-4 annealed to 0, and evaluations of 50 episodes every 300k, "
              "which scored -64 to 3 up to 5.7M, 11.0 at 6.0M (the network kept), then -12 to 2. 1 "
              "test episode scores above 300 and 3 above 250, 37 end above zero and 35 below -50. "
              "Before it, two workers at a constant 2e-4 for 12M steps (4,517 s) kept a network "
              "(step 9.6M's) that tested -14.98. A second stage from the shipped agent (init_from "
              "it, a step of 1.5e-4 annealed over 6M steps, otherwise the same) was stopped at "
              "2.2M steps: no evaluation after its first (300k) beat it. From scratch, with one "
              "worker for 1.8M steps (1,767 s), the walker's settings never stopped falling (-90 "
              "to -123)."),
    "BipedalWalker-v3": Tuned(
        settings={**DISCRETE_WALKER, "total_steps": 2_500_000,
                  "ent_coef": 0.0, "init_log_std": -0.5},
        command="rlcourse train a3c --env BipedalWalker-v3 --workers 2 --seed 0 --total-steps "
                "2500000 --set t_max=32 --set learning_rate=2e-4 --set optimizer=adam --set "
                "gae_lambda=0.95 --set ent_coef=0.0 --set max_grad_norm=0.5 --set "
                "init_log_std=-0.5 --set eval_interval=100000 --set eval_episodes=20 --out "
                "runs/a3c-bw-gauss --no-progress",
        result="190.18 +- 114.35 (min -52.03, max 302.53) over 100 greedy test episodes "
               "(evaluation seed 10000), seed 0, 2 workers; the report has no such cell",
        agent="notebooks/agents/a3c-BipedalWalker-v3",
        notes="The Gaussian policy on the walker's own four torques, beside the discrete walker: "
              "no entropy bonus, and a standard deviation starting at exp(-0.5) = 0.61 of the unit "
              "torque range. The last evaluation (2.5M steps, 219 over 20 episodes) was the best "
              "and is the network kept, so a longer run may do better."),
    "rlcourse/FlappyBirdVector-v0": Tuned(
        settings={**LUNAR_LANDER, "total_steps": 12_000_000,
                  "workers": 4, "learning_rate": 3e-4, "anneal_lr": True,
                  "ent_coef": 0.01, "hidden_sizes": [128, 128],
                  "value_hidden_sizes": [128, 128],
                  "eval_interval": 100_000, "eval_episodes": 10},
        command="rlcourse train a3c --env rlcourse/FlappyBirdVector-v0 --workers 4 --seed 0 "
                "--total-steps 12000000 --set t_max=32 --set learning_rate=3e-4 --set "
                "anneal_lr=true --set optimizer=adam --set gae_lambda=0.95 --set ent_coef=0.01 "
                "--set max_grad_norm=0.5 --set hidden_sizes=128,128 --set "
                "value_hidden_sizes=128,128 --set eval_interval=100000 --set eval_episodes=10 "
                "--out runs/flappy12m --no-progress",
        result="169.03 +- 93.92 pipes passed (min 4, max 264, the 10,000-frame cap) over 100 "
               "greedy test episodes (evaluation seed 10000), seed 0, 4 workers on 2 cores; the "
               "DQN/A3C/DDPG comparison report's A3C (109.78) played from pixels, so Table 1's "
               "cell is the pixel agent's",
        agent="notebooks/agents/a3c-FlappyBirdVector-v0",
        notes="Flappy Bird from the game's 12 features. One worker (entropy 0.01) collapsed to "
              "never flapping, and two (entropy 0.03) to flapping half the time, both within "
              "350k steps; 4 workers with the step annealed to 0 kept learning. The "
              "evaluations (10 episodes every 100k, returns) rose until about 8M steps; the "
              "network kept is step 8.3M's (940). A 9M-step schedule stopped at 7.24M tested "
              "47.93, a 6M-step run 27.22."),
    "rlcourse/FlappyBirdPixels-v0": Tuned(
        settings={"total_steps": 10_000_000, "workers": 4, "t_max": 32,
                  "learning_rate": 1e-4, "anneal_lr": True, "gamma": 0.99,
                  "vf_coef": 0.5, "ent_coef": 0.01, "eval_interval": 250_000,
                  "eval_episodes": 5},
        command="rlcourse train a3c --env rlcourse/FlappyBirdPixels-v0 --workers 4 --seed 0 "
                "--total-steps 10000000 --set t_max=32 --set learning_rate=1e-4 --set "
                "anneal_lr=true --set gamma=0.99 --set vf_coef=0.5 --set ent_coef=0.01 --set "
                "eval_interval=250000 --set eval_episodes=5 --out "
                "notebooks/agents/a3c-FlappyBirdPixels-v0 --no-progress",
        result="148.18 +- 92.32 pipes passed (max 264, the 10,000-frame cap) over 100 greedy "
               "test episodes (evaluation seed 10000), 95% interval [129.99, 166.37], seed 0, 4 "
               "workers on 2 cores, above the DQN/A3C/DDPG comparison report's A3C (109.78) on "
               "the report's input",
        agent="notebooks/agents/a3c-FlappyBirdPixels-v0",
        notes="The DQN/A3C/DDPG comparison report's A3C on its own input, 4 stacked 84 x 84 "
              "frames: its network (three conv layers and 512 units, the DQN trunk, one head "
              "for the policy and one for the value), and its settings where it gives them (4 "
              "workers, a step of 1e-4, gamma 0.99, 32-step rollouts, value loss weight 0.5); "
              "shared RMSProp and entropy 0.01 as in Mnih et al., the step annealed to 0 over "
              "10M steps. It learned fast: greedy evaluations (5 episodes, returns) of 7.2, "
              "58.8, 494.0 and 716.6 at 250k, 500k, 750k and 1M steps, then 968.3 at 1.07M, "
              "where it was stopped (SIGTERM) after 5,745 s of training across three sittings "
              "(`rlcourse train --resume`, each resume in its config.json); that network is the "
              "one kept. About 220 steps/s with 4 worker processes on 2 cores. It trained in "
              "notebooks/agents/training/ and was moved here with its resumable state removed, "
              "so its command names this folder; the plain command runs the whole 10M-step "
              "budget."),
    "rlcourse/LapRacetrack-v0": Tuned(
        settings={"total_steps": 400_000, "workers": 1, "t_max": 32,
                  "gamma": 0.9, "gae_lambda": 0.95, "learning_rate": 5e-4,
                  "anneal_lr": True,
                  "optimizer": "adam", "ent_coef": 0.0, "max_grad_norm": 0.5,
                  "hidden_sizes": [256, 256], "value_hidden_sizes": [256, 256],
                  "init_log_std": -0.5, "eval_interval": 20_000,
                  "eval_episodes": 10},
        command="rlcourse train a3c --env rlcourse/LapRacetrack-v0 --workers 1 --seed 0 "
                "--total-steps 400000 --set t_max=32 --set gamma=0.9 --set gae_lambda=0.95 --set "
                "learning_rate=5e-4 --set anneal_lr=true --set optimizer=adam --set ent_coef=0.0 "
                "--set max_grad_norm=0.5 --set hidden_sizes=256,256 --set "
                "value_hidden_sizes=256,256 --set init_log_std=-0.5 --set eval_interval=20000 "
                "--set eval_episodes=10 --out runs/a3c-rt-a --no-progress",
        result="159.6 / 125.7 / 69.4 with 0 / 3 / 8 other vehicles over 100 test episodes each, "
               "seed 0, one worker (the racetrack paper's A3C, 8 and 16 workers: 92 / 92 / 29)",
        agent="notebooks/agents/a3c-LapRacetrack-v0",
        notes="The racetrack paper's environment, trained with 3 other vehicles as the paper did, "
              "with lesson 08's PPO settings where A3C has them: gamma 0.9, lambda 0.95, a step of "
              "5e-4 annealed to 0 as in Mnih et al., two layers of 256, log-std -0.5, no entropy "
              "bonus. One worker is pinned, so that the plain command repeats the shipped run on "
              "any machine (--workers still overrides it); the other core trained the DDPG walker "
              "meanwhile."),
}
