"""A2C: the rollout's bootstrap at truncation and termination, the update hook, determinism,
the command line and the CartPole learning test."""

import json

import numpy as np
import pytest
import torch

from rlcourse.advantages import generalized_advantages
from rlcourse.algos.a2c import (
    DEFAULTS,
    A2CConfig,
    Rollout,
    a2c_update,
    act_fn_from_checkpoint,
    collect_rollout,
    make_optimizer,
    train,
)
from rlcourse.cli import main
from rlcourse.envs.vector import make_vector_env
from rlcourse.evaluation import evaluate
from rlcourse.networks import ActorCritic, ActorCriticSpec, policy_spec_for
from rlcourse.training import VectorStepper


def small_model(shared: bool = False) -> ActorCritic:
    import gymnasium as gym

    torch.manual_seed(0)
    spec = policy_spec_for(gym.spaces.Box(-1, 1, (4,)), gym.spaces.Discrete(2), [16])
    return ActorCritic(ActorCriticSpec(spec, shared, [16]))


def test_rollout_bootstraps_from_the_final_observation_at_truncation_only():
    """One environment, a rollout of 4 steps: a truncation after step 1 (then a reset-only
    step), a termination at step 3. Values are made up, so every target is checkable by hand."""
    gamma, lam = 0.9, 1.0
    rewards = torch.tensor([[1.0], [1.0], [0.0], [1.0]])
    # V(s_0), V(s_1 = final obs of episode 1), V(s_2 = reset obs), V(s_3), V(s_4 = terminal)
    values = torch.tensor([[10.0], [20.0], [30.0], [40.0], [50.0]])
    terminated = torch.tensor([[False], [False], [False], [True]])
    truncated = torch.tensor([[True], [False], [False], [False]])
    valid = torch.tensor([[True], [False], [True], [True]])
    # Step 1 here is the reset-only step: its row is not a transition.
    advantages = generalized_advantages(rewards, values, terminated, truncated, gamma, lam,
                                        valid)
    assert advantages[0, 0] == pytest.approx(1.0 + gamma * 20.0 - 10.0)  # bootstrap V(final)
    assert advantages[1, 0] == 0.0
    # The second episode: steps 2 and 3, terminated: no bootstrap from V(s_4) = 50.
    assert advantages[3, 0] == pytest.approx(1.0 - 40.0)
    assert advantages[2, 0] == pytest.approx(0.0 + gamma * 40.0 - 30.0 + gamma * (1.0 - 40.0))


def test_collected_rollout_marks_reset_steps_and_keeps_final_observations():
    envs = make_vector_env("CartPole-v1", 2, env_kwargs={"max_episode_steps": 3})
    stepper = VectorStepper(envs, seed=0, obs_dtype=np.float32)
    rollout = collect_rollout(stepper, small_model(), 8, envs.single_action_space)
    stepper.close()
    assert rollout.obs.shape == (9, 2, 4) and rollout.actions.shape == (8, 2)
    # Truncated every 3 steps (unless it fell first); the step after an end only resets.
    ended = rollout.terminated | rollout.truncated
    for t in range(7):
        assert bool((~rollout.valid[t + 1] == ended[t]).all())
    assert rollout.truncated.any()
    assert (rollout.rewards[~rollout.valid] == 0).all()


def fixed_rollout() -> Rollout:
    envs = make_vector_env("CartPole-v1", 4, env_kwargs={"max_episode_steps": 6})
    stepper = VectorStepper(envs, seed=1, obs_dtype=np.float32)
    torch.manual_seed(1)
    rollout = collect_rollout(stepper, small_model(), 10, envs.single_action_space)
    stepper.close()
    return rollout


@pytest.mark.parametrize("shared", [False, True])
def test_update_moves_the_policy_towards_positive_advantages_and_reports_metrics(shared):
    model = small_model(shared)
    config = A2CConfig(learning_rate=1e-2, optimizer="adam", ent_coef=0.01)
    rollout = fixed_rollout()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    metrics = a2c_update(model, make_optimizer(model, config), rollout, config)
    assert set(metrics) == {"policy_loss", "value_loss", "entropy", "explained_variance",
                            "grad_norm"}
    assert metrics["entropy"] == pytest.approx(np.log(2), abs=0.05)  # near-uniform at init
    assert any(not torch.equal(before[k], v) for k, v in model.state_dict().items())


def test_train_runs_a_students_update_in_the_real_loop():
    calls = []

    def update(model, optimizer, rollout, config):
        calls.append(rollout.rewards.shape)
        return a2c_update(model, optimizer, rollout, config)

    config = A2CConfig(total_steps=2_000, num_envs=4, n_steps=5)
    hooked, plain = train(config, progress=False, update_fn=update), train(config,
                                                                           progress=False)
    assert calls and all(shape == (5, 4) for shape in calls)
    assert hooked.log.returns == plain.log.returns
    assert len(hooked.updates.rows) == len(calls)


def test_same_seed_same_run_and_a_gaussian_policy_trains():
    config = A2CConfig(env_id="rlcourse/ContinuousCartPole-v0", total_steps=3_000)
    first, second = train(config, progress=False), train(config, progress=False)
    assert first.log.returns == second.log.returns and len(first.log) > 10
    act = act_fn_from_checkpoint(first.checkpoint(), "rlcourse/ContinuousCartPole-v0")
    assert act(np.zeros((3, 4), dtype=np.float32)).shape == (3, 1)


def test_cli_trains_evaluates_and_records_a2c(tmp_path, capsys):
    out = tmp_path / "a2c"
    assert main(["train", "a2c", "--env", "CartPole-v1", "--total-steps", "3000", "--set",
                 "eval_interval=1000", "--set", "eval_episodes=2", "--out", str(out),
                 "--no-progress"]) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["selected_step"] in [e["steps"] for e in config["evaluations"]]
    header = (out / "updates.csv").read_text().splitlines()[0]
    assert header == "update,step,policy_loss,value_loss,entropy,explained_variance,grad_norm"
    capsys.readouterr()
    assert main(["evaluate", str(out), "--episodes", "3", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"] == 3


@pytest.mark.learning
def test_a2c_solves_cartpole():
    result = train(A2CConfig(**{**DEFAULTS["CartPole-v1"], "seed": 0}), progress=False)
    act = act_fn_from_checkpoint(result.checkpoint(), "CartPole-v1")
    score = evaluate(act, "CartPole-v1", episodes=100, seed=10_000)
    assert score.mean >= 475, score


def test_observation_statistics_travel_with_the_agent():
    config = A2CConfig(total_steps=2_000, normalize_observations=True, eval_interval=1_000,
                       eval_episodes=2)
    result = train(config, progress=False)
    checkpoint = result.checkpoint()
    stats = checkpoint["obs_normalizer"]
    assert stats["mean"].shape == (4,) and stats["count"] > 1_000
    act = act_fn_from_checkpoint(checkpoint, "CartPole-v1")
    kept = result.normalizer.normalize(np.ones((2, 4)))
    with torch.no_grad():
        expected = result.model.act(torch.as_tensor(kept), deterministic=True).numpy()
    np.testing.assert_array_equal(act(np.ones((2, 4), dtype=np.float32)), expected)


def test_shipped_lunar_lander_agent_loads_and_lands(capsys):
    from pathlib import Path

    run_dir = Path(__file__).resolve().parents[1] / "notebooks" / "agents" / "a2c-LunarLander-v3"
    # Shipped agents keep their logs compressed (python -m rlcourse.tools.compress_logs).
    assert {p.name for p in run_dir.iterdir()} >= {"config.json", "metrics.csv.gz",
                                                    "updates.csv.gz", "model.pt", "curve.png"}
    assert sum(p.stat().st_size for p in run_dir.iterdir()) < 2_000_000
    config = json.loads((run_dir / "config.json").read_text())
    assert config["algo"] == "a2c" and config["selected_step"] in [
        e["steps"] for e in config["evaluations"]]
    # The settings it was made with are the defaults: the same command makes the same run.
    assert config["config"] == {**config["config"], **DEFAULTS["LunarLander-v3"]}
    capsys.readouterr()
    assert main(["evaluate", str(run_dir), "--episodes", "10", "--seed", "10000", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["mean"] >= 180, summary  # 100 episodes: 206.39 (RESULTS.md); RL Zoo A2C 155.8
