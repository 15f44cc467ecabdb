"""PPO: the clipped surrogate and value losses against hand-computed values, the update's
metrics and early stop, reward scaling, determinism, the command line and the CartPole
learning test."""

import json
import math

import numpy as np
import pytest
import torch

from rlcourse.algos.a2c import collect_rollout
from rlcourse.algos.ppo import (
    DEFAULTS,
    PPOConfig,
    act_fn_from_checkpoint,
    clipped_surrogate_loss,
    clipped_value_loss,
    ppo_update,
    train,
)
from rlcourse.cli import main
from rlcourse.envs.vector import make_vector_env
from rlcourse.evaluation import evaluate
from rlcourse.networks import ActorCritic, ActorCriticSpec, policy_spec_for
from rlcourse.training import RewardScaler, VectorStepper


def test_clipped_surrogate_matches_the_objective_case_by_case():
    """ratios 0.5, 1.0, 1.5 against A = +1 and A = -1, eps = 0.2: min(rho A, clip(rho) A)."""
    ratios = torch.tensor([0.5, 1.0, 1.5, 0.5, 1.0, 1.5])
    advantages = torch.tensor([1.0, 1.0, 1.0, -1.0, -1.0, -1.0])
    old = torch.zeros(6)
    log_probs = torch.log(ratios).requires_grad_()
    loss = clipped_surrogate_loss(log_probs, old, advantages, 0.2)
    # A > 0: min(0.5, 0.8) = 0.5, 1.0, min(1.5, 1.2) = 1.2
    # A < 0: min(-0.5, -0.8) = -0.8, -1.0, min(-1.5, -1.2) = -1.5
    expected = -(0.5 + 1.0 + 1.2 - 0.8 - 1.0 - 1.5) / 6
    assert loss.item() == pytest.approx(expected)
    loss.backward()
    # Where the clip is active the objective is flat in theta: no gradient.
    grad = log_probs.grad
    assert grad[2] == 0 and grad[3] == 0  # rho 1.5 with A > 0, rho 0.5 with A < 0
    assert grad[0] != 0 and grad[5] != 0  # the pessimistic side keeps its gradient
    assert grad[1] == pytest.approx(-1 / 6) and grad[4] == pytest.approx(1 / 6)


def test_surrogate_treats_old_log_probs_and_advantages_as_constants():
    old = torch.zeros(3, requires_grad=True)
    advantages = torch.ones(3, requires_grad=True)
    clipped_surrogate_loss(torch.zeros(3, requires_grad=True), old, advantages, 0.2).backward()
    assert old.grad is None and advantages.grad is None


def test_clipped_value_loss_takes_the_larger_error():
    values = torch.tensor([2.0, 0.0, 1.05], requires_grad=True)
    old_values = torch.tensor([1.0, 1.0, 1.0])
    returns = torch.tensor([3.0, 1.0, 0.0])
    assert clipped_value_loss(values, old_values, returns, 0.0).item() == pytest.approx(
        (1 + 1 + 1.05**2) / 3)
    # clipped values: 1.1, 0.9, 1.05 -> errors (1.9^2 vs 1^2), (0.1^2 vs 1), (1.05^2 both)
    expected = (1.9**2 + 1.0 + 1.05**2) / 3
    assert clipped_value_loss(values, old_values, returns, 0.1).item() == pytest.approx(expected)


def small_model() -> ActorCritic:
    import gymnasium as gym

    torch.manual_seed(0)
    spec = policy_spec_for(gym.spaces.Box(-1, 1, (4,)), gym.spaces.Discrete(2), [16])
    return ActorCritic(ActorCriticSpec(spec, False, [16]))


def fixed_rollout():
    envs = make_vector_env("CartPole-v1", 4, env_kwargs={"max_episode_steps": 6})
    stepper = VectorStepper(envs, seed=1, obs_dtype=np.float32)
    torch.manual_seed(1)
    rollout = collect_rollout(stepper, small_model(), 16, envs.single_action_space)
    stepper.close()
    return rollout


def test_update_reports_what_ppo_watches_and_stops_early_on_kl():
    rollout = fixed_rollout()
    config = PPOConfig(n_epochs=8, batch_size=16, learning_rate=1e-2)
    model = small_model()
    metrics = ppo_update(model, torch.optim.Adam(model.parameters(), lr=1e-2), rollout, config)
    assert set(metrics) == {"policy_loss", "value_loss", "entropy", "approx_kl",
                            "clip_fraction", "grad_norm", "explained_variance", "epochs"}
    assert metrics["epochs"] == 8 and metrics["approx_kl"] > 0
    # The first epoch starts at pi_old: a tiny target KL stops after one epoch.
    model = small_model()
    early = PPOConfig(n_epochs=8, batch_size=16, learning_rate=1e-2, target_kl=1e-6)
    metrics = ppo_update(model, torch.optim.Adam(model.parameters(), lr=1e-2), rollout, early)
    assert metrics["epochs"] == 1


def test_update_leaves_out_reset_only_steps():
    """Rows that are not transitions must not enter any minibatch: making their actions
    invalid (out of range) would raise inside log_prob if they did."""
    rollout = fixed_rollout()
    assert (~rollout.valid).any()
    actions = rollout.actions.clone()
    actions[~rollout.valid] = 7
    broken = type(rollout)(rollout.obs, actions, rollout.rewards, rollout.terminated,
                           rollout.truncated, rollout.valid)
    model = small_model()
    config = PPOConfig(n_epochs=2, batch_size=8)
    with pytest.raises((IndexError, RuntimeError)):
        ppo_update(model, torch.optim.Adam(model.parameters()), broken, config)
    actions[~rollout.valid] = 0
    ok = type(rollout)(rollout.obs, actions, rollout.rewards, rollout.terminated,
                       rollout.truncated, rollout.valid)
    first = ppo_update(small_model(), torch.optim.Adam(small_model().parameters()), ok, config)
    assert math.isfinite(first["policy_loss"])


def test_reward_scaler_divides_by_the_discounted_returns_spread():
    scaler = RewardScaler(num_envs=1, gamma=0.5)
    rewards = torch.ones(4, 1)
    none = torch.zeros(4, 1, dtype=torch.bool)
    valid = torch.ones(4, 1, dtype=torch.bool)
    scaled = scaler.scale(rewards, none, none, valid)
    returns = np.array([1.0, 1.5, 1.75, 1.875])  # G <- 0.5 G + 1
    prior = 1e-4  # RunningMeanStd's prior count, with variance 1 at mean 0
    mean = returns.sum() / (4 + prior)
    var = (prior * 1 + (returns**2).sum() - (4 + prior) * mean**2 + prior * mean**2) / (4 + prior)
    np.testing.assert_allclose(scaled.numpy().ravel(), 1 / np.sqrt(var + 1e-8), rtol=1e-3)
    # An episode end resets the running return.
    ended = torch.tensor([[True], [False], [False], [False]])
    scaler.scale(rewards, ended, none, valid)
    assert scaler.returns[0] == pytest.approx(1.75)


def test_same_seed_same_run_and_gaussian_policy_with_normalisation():
    config = PPOConfig(env_id="rlcourse/ContinuousCartPole-v0", total_steps=2_048, n_steps=64,
                       num_envs=4, n_epochs=2, normalize_observations=True,
                       normalize_rewards=True, eval_interval=1_024, eval_episodes=2)
    first, second = train(config, progress=False), train(config, progress=False)
    assert first.log.returns == second.log.returns and len(first.log) > 10
    assert [r["approx_kl"] for r in first.updates.rows] == [
        r["approx_kl"] for r in second.updates.rows]
    checkpoint = first.checkpoint()
    assert checkpoint["algo"] == "ppo" and "obs_normalizer" in checkpoint
    act = act_fn_from_checkpoint(checkpoint, "rlcourse/ContinuousCartPole-v0")
    assert act(np.zeros((3, 4), dtype=np.float32)).shape == (3, 1)


def test_default_initialisation_switch_changes_the_weights():
    config = PPOConfig(total_steps=256, n_steps=32, num_envs=8, n_epochs=1)
    orthogonal = train(config, progress=False).model
    default = train(PPOConfig(**{**config.__dict__, "orthogonal_init": False}),
                    progress=False).model
    # The first layer is 64 x 4: orthogonal columns of norm sqrt 2 give W^T W = 2 I.
    w = default.policy_head[0].weight.detach()
    assert not torch.allclose(w.T @ w, torch.eye(4) * 2, atol=0.3)
    w = orthogonal.policy_head[0].weight.detach()
    assert torch.allclose(w.T @ w, torch.eye(4) * 2, atol=0.3)


def test_train_runs_a_students_update_in_the_real_loop():
    calls = []

    def update(model, optimizer, rollout, config):
        calls.append(rollout.rewards.shape)
        return ppo_update(model, optimizer, rollout, config)

    config = PPOConfig(total_steps=1_024, num_envs=4, n_steps=32, n_epochs=2)
    hooked, plain = train(config, progress=False, update_fn=update), train(config,
                                                                           progress=False)
    assert len(calls) >= 8 and all(shape == (32, 4) for shape in calls)
    assert hooked.log.returns == plain.log.returns
    assert len(hooked.updates.rows) == len(calls)


def test_bad_settings_say_what_is_accepted():
    with pytest.raises(ValueError, match="clip_range must be positive"):
        PPOConfig(clip_range=0).validate()
    with pytest.raises(ValueError, match="batch_size"):
        PPOConfig(batch_size=1).validate()


def test_cli_trains_evaluates_and_records_ppo(tmp_path, capsys):
    out = tmp_path / "ppo"
    assert main(["train", "ppo", "--env", "CartPole-v1", "--total-steps", "2048", "--set",
                 "eval_interval=1024", "--set", "eval_episodes=2", "--out", str(out),
                 "--no-progress"]) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["algo"] == "ppo"
    header = (out / "updates.csv").read_text().splitlines()[0].split(",")
    assert {"approx_kl", "clip_fraction", "explained_variance", "entropy"} <= set(header)
    capsys.readouterr()
    assert main(["evaluate", str(out), "--episodes", "3", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"] == 3


@pytest.mark.learning
def test_ppo_solves_cartpole():
    result = train(PPOConfig(**{**DEFAULTS["CartPole-v1"], "seed": 0}), progress=False)
    act = act_fn_from_checkpoint(result.checkpoint(), "CartPole-v1")
    score = evaluate(act, "CartPole-v1", episodes=100, seed=10_000)
    assert score.mean >= 475, score


@pytest.mark.parametrize("env_id,floor", [("LunarLander-v3", 230.0),
                                          ("LunarLanderContinuous-v3", 230.0)])
def test_shipped_lunar_lander_agents_load_and_land(env_id, floor, capsys):
    from pathlib import Path

    run_dir = Path(__file__).resolve().parents[1] / "notebooks" / "agents" / f"ppo-{env_id}"
    config = json.loads((run_dir / "config.json").read_text())
    assert config["algo"] == "ppo" and config["selected_step"] in [
        e["steps"] for e in config["evaluations"]]
    # Made with the defaults: the command in config.json makes the same run.
    assert config["config"] == {**config["config"], **DEFAULTS[env_id]}
    capsys.readouterr()
    assert main(["evaluate", str(run_dir), "--episodes", "10", "--seed", "10000", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["mean"] >= floor, summary  # 100 episodes: 265.12 and 275.63 (RESULTS.md)
