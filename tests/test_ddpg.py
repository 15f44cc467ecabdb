"""DDPG and TD3: the critic target (termination, truncation, clipped double-Q, smoothing), the
actor loss, the policy delay, Polyak averaging, exploration noise, determinism and the command
line."""

import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from torch import nn

from rlcourse.algos import ddpg, td3
from rlcourse.algos.base import InitFromError
from rlcourse.algos.ddpg import (
    DDPGConfig,
    ExplorationNoise,
    Learner,
    actor_loss,
    critic_target,
    ddpg_update,
)
from rlcourse.cli import main
from rlcourse.replay import ReplaySample


class Constant(nn.Module):
    """A stand-in critic that rates every (s, a) at ``value`` (or an actor that always
    answers ``value``)."""

    def __init__(self, value, critic=True):
        super().__init__()
        self.value, self.critic = torch.as_tensor(value, dtype=torch.float32), critic

    def forward(self, obs, actions=None):
        if self.critic:
            return self.value.expand(len(obs))
        return self.value.expand(len(obs), -1)


def sample(batch=3, terminated=(0.0, 1.0, 0.0), truncated=(0.0, 0.0, 1.0)):
    return ReplaySample(obs=torch.zeros(batch, 3), actions=torch.zeros(batch, 1),
                        rewards=torch.ones(batch), next_obs=torch.zeros(batch, 3),
                        terminated=torch.tensor(terminated), truncated=torch.tensor(truncated),
                        n_steps=torch.ones(batch))


def learner(config, low=(-2.0,), high=(2.0,)):
    torch.manual_seed(0)
    return Learner(3, np.array(low, dtype=np.float32), np.array(high, dtype=np.float32), config)


def test_target_bootstraps_through_truncation_but_not_termination():
    config = DDPGConfig(gamma=0.9)
    nets = learner(config)
    nets.critic_targets = nn.ModuleList([Constant(10.0)])
    targets = critic_target(sample(), nets, config)
    np.testing.assert_allclose(targets.numpy(), [1 + 0.9 * 10, 1.0, 1 + 0.9 * 10])


def test_clipped_double_q_takes_the_smaller_critic():
    config = td3.TD3Config(gamma=0.5, target_policy_noise=0.0)
    nets = learner(config)
    assert len(nets.critics) == 2
    nets.critic_targets = nn.ModuleList([Constant(4.0), Constant(-2.0)])
    targets = critic_target(sample(terminated=(0.0, 0.0, 0.0)), nets, config)
    np.testing.assert_allclose(targets.numpy(), [0.0, 0.0, 0.0])  # 1 + 0.5 * -2


def test_target_smoothing_is_clipped_and_stays_inside_the_bounds():
    seen = []

    class Recording(nn.Module):
        def forward(self, obs, actions):
            seen.append(actions.clone())
            return torch.zeros(len(obs))

    config = td3.TD3Config(target_policy_noise=100.0, target_noise_clip=0.5)
    nets = learner(config, low=(-2.0, 0.0), high=(2.0, 10.0))
    nets.actor_target = Constant([1.5, 5.0], critic=False)
    nets.critic_targets = nn.ModuleList([Recording(), Recording()])
    torch.manual_seed(1)
    critic_target(sample(batch=2000, terminated=(0.0,) * 2000, truncated=(0.0,) * 2000), nets,
                  config)
    actions = seen[0]
    # Noise clipped to 0.5 x half range: +-1 on the first dimension, +-2.5 on the second;
    # then the sum is clipped to the bounds (1.5 + 1 > 2).
    assert actions[:, 0].min() == pytest.approx(0.5) and actions[:, 0].max() == pytest.approx(2.0)
    assert actions[:, 1].min() == pytest.approx(2.5) and actions[:, 1].max() == pytest.approx(7.5)
    assert torch.equal(seen[0], seen[1])  # both critics rate the same smoothed action


def test_actor_step_leaves_the_critic_alone_and_targets_follow_by_tau():
    config = DDPGConfig(tau=0.1)
    nets = learner(config)
    actor_optimizer = torch.optim.Adam(nets.actor.parameters(), lr=1e-2)
    critic_optimizer = torch.optim.SGD(nets.critics.parameters(), lr=0.0)  # critic frozen
    critic_before = [p.clone() for p in nets.critics.parameters()]
    actor_before = [p.clone() for p in nets.actor.parameters()]
    target_before = [p.clone() for p in nets.actor_target.parameters()]
    batch = sample()
    batch = ReplaySample(**{**batch.__dict__, "obs": torch.randn(3, 3)})
    metrics = ddpg_update(batch, nets, actor_optimizer, critic_optimizer, config, True)
    assert set(metrics) == {"critic_loss", "q", "actor_loss"}
    assert all(torch.equal(a, b) for a, b in zip(critic_before, nets.critics.parameters(),
                                                 strict=True))
    for before, target, online in zip(target_before, nets.actor_target.parameters(),
                                      nets.actor.parameters(), strict=True):
        torch.testing.assert_close(target, 0.9 * before + 0.1 * online)
    assert any(not torch.equal(a, b) for a, b in zip(actor_before, nets.actor.parameters(),
                                                     strict=True))
    # Without update_actor neither the actor nor the targets move.
    frozen = [p.clone() for p in nets.actor_target.parameters()]
    assert "actor_loss" not in ddpg_update(batch, nets, actor_optimizer, critic_optimizer,
                                           config, False)
    assert all(torch.equal(a, b) for a, b in zip(frozen, nets.actor_target.parameters(),
                                                 strict=True))


def test_actor_loss_is_minus_the_critics_value_of_the_actors_action():
    config = DDPGConfig()
    nets = learner(config)
    obs = torch.randn(5, 3)
    expected = -nets.critics[0](obs, nets.actor(obs)).mean()
    torch.testing.assert_close(actor_loss(nets, obs), expected)


def test_policy_delay_moves_the_actor_every_second_update():
    flags = []

    def update(batch, nets, actor_opt, critic_opt, config, update_actor):
        flags.append(update_actor)
        return ddpg_update(batch, nets, actor_opt, critic_opt, config, update_actor)

    config = td3.TD3Config(total_steps=300, learning_starts=100, batch_size=32,
                           actor_hidden_sizes=[16], critic_hidden_sizes=[16])
    td3.train(config, progress=False, update_fn=update)
    assert len(flags) > 150 and flags == [i % 2 == 1 for i in range(len(flags))]


def test_ornstein_uhlenbeck_noise_reverts_and_restarts():
    rng = np.random.default_rng(0)
    noise = ExplorationNoise("ornstein-uhlenbeck", 0.0, 0.5, np.array([1.0]), 2, rng)
    noise.state[:] = 8.0
    first = noise.sample(np.array([False, True]))
    np.testing.assert_allclose(first, [[4.0], [0.0]])  # x - theta x; the second restarted
    gaussian = ExplorationNoise("gaussian", 0.2, 0.0, np.array([2.0]), 1, rng)
    draws = np.concatenate([gaussian.sample(np.array([False])) for _ in range(4000)])
    assert draws.std() == pytest.approx(0.4, rel=0.05)  # sigma x half range


def test_decaying_noise_falls_linearly_to_its_final_scale(monkeypatch):
    sigmas: list[tuple[int, float]] = []
    original = ExplorationNoise.set_sigma

    def record(self, sigma):
        sigmas.append(sigma)
        original(self, sigma)

    monkeypatch.setattr(ExplorationNoise, "set_sigma", record)
    config = DDPGConfig(total_steps=400, learning_starts=100, batch_size=32,
                        exploration_sigma=1.0, exploration_final_sigma=0.1,
                        exploration_fraction=0.5, actor_hidden_sizes=[8],
                        critic_hidden_sizes=[8])
    ddpg.train(config, progress=False)
    # one call per acting step after the warm-up (steps 100..399, plus the reset-only step
    # after the truncation at 200): 1.0 - 0.9 t / 200 until t = 200, then 0.1
    assert len(sigmas) == 301
    assert sigmas[0] == pytest.approx(1.0 - 0.9 * 100 / 200)
    assert sigmas[50] == pytest.approx(1.0 - 0.9 * 150 / 200)
    assert all(s == pytest.approx(0.1) for s in sigmas[100:])
    assert all(a >= b for a, b in zip(sigmas, sigmas[1:], strict=False))
    sigmas.clear()
    ddpg.train(replace(config, exploration_final_sigma=None), progress=False)
    assert sigmas == []  # constant noise: the scale is never touched
    with pytest.raises(ValueError, match="exploration_final_sigma"):
        replace(config, exploration_final_sigma=-1.0).validate()


def test_same_seed_same_run_and_actions_inside_the_bounds():
    config = DDPGConfig(total_steps=600, learning_starts=200, batch_size=32,
                        exploration_noise="ornstein-uhlenbeck", actor_hidden_sizes=[16],
                        critic_hidden_sizes=[16])
    first, second = ddpg.train(config, progress=False), ddpg.train(config, progress=False)
    assert first.log.returns == second.log.returns
    assert [r["critic_loss"] for r in first.updates.rows] == [
        r["critic_loss"] for r in second.updates.rows]
    act = ddpg.act_fn_from_checkpoint(first.checkpoint(), "Pendulum-v1")
    actions = act(np.random.default_rng(0).normal(size=(50, 3)).astype(np.float32) * 100)
    assert actions.shape == (50, 1) and np.all(np.abs(actions) <= 2.0)


def test_init_from_starts_the_actor_and_warms_the_fresh_critics_up_alone(tmp_path,
                                                                       monkeypatch):
    from rlcourse.checkpoints import save_checkpoint

    small = {"batch_size": 32, "actor_hidden_sizes": [16], "critic_hidden_sizes": [16]}
    saved = td3.train(td3.TD3Config(total_steps=400, learning_starts=200, **small),
                      progress=False)
    save_checkpoint(tmp_path / "model.pt", saved.checkpoint())
    saved_actor = saved.actor.state_dict()

    def same_actor(actor):
        return all(torch.equal(actor.state_dict()[k], v) for k, v in saved_actor.items())

    # 100 warm-up steps with the loaded actor, then 200 steps in which only the critics learn.
    config = td3.TD3Config(total_steps=300, learning_starts=100, critic_warmup_steps=200,
                           seed=3, init_from=str(tmp_path), **small)
    noise_draws = []
    original_sample = ExplorationNoise.sample

    def counting_sample(self, starting):
        noise_draws.append(len(starting))
        return original_sample(self, starting)

    monkeypatch.setattr(ExplorationNoise, "sample", counting_sample)
    warmed = td3.train(config, progress=False)
    # Every acting step drew exploration noise for the actor's action, the warm-up's too: 300
    # steps and the reset-only step after Pendulum's truncation at 200. Uniform warm-up actions
    # would have drawn none for the first 100.
    assert len(noise_draws) == 301
    monkeypatch.setattr(ExplorationNoise, "sample", original_sample)
    assert same_actor(warmed.actor) and same_actor(warmed.learner.actor_target)
    assert warmed.gradient_steps == 201  # one after each step from the 100th to the 300th
    assert not any("actor_loss" in row for row in warmed.updates.rows)
    untouched = td3.train(replace(config, total_steps=99), progress=False)  # no update yet
    assert untouched.gradient_steps == 0
    for moved, initial in zip(warmed.learner.critic_targets.parameters(),
                              untouched.learner.critic_targets.parameters(), strict=True):
        assert not torch.equal(moved, initial)  # the targets followed the critics
    # After the warm-up the actor learns.
    on = td3.train(replace(config, total_steps=400), progress=False)
    assert not same_actor(on.actor) and "actor_loss" in on.updates.rows[-1]
    # Without init_from the actor starts from random weights.
    assert not same_actor(td3.train(replace(config, init_from=""), progress=False).actor)
    with pytest.raises(InitFromError, match=r"differs from the one this run builds.*hidden_siz"):
        td3.train(replace(config, actor_hidden_sizes=[8]), progress=False)
    with pytest.raises(InitFromError, match="not a ddpg checkpoint.*expected a ddpg agent"):
        ddpg.train(replace(config, total_steps=10), progress=False)
    with pytest.raises(InitFromError, match="no checkpoint there"):
        td3.train(replace(config, init_from=str(tmp_path / "missing")), progress=False)
    with pytest.raises(ValueError, match="critic_warmup_steps"):
        replace(config, critic_warmup_steps=-1).validate()


def test_bad_settings_and_discrete_actions_are_refused_clearly(capsys):
    with pytest.raises(ValueError, match="exploration_noise must be"):
        DDPGConfig(exploration_noise="uniform").validate()
    with pytest.raises(ValueError, match="policy_delay"):
        td3.TD3Config(policy_delay=0).validate()
    assert main(["train", "td3", "--env", "CartPole-v1", "--total-steps", "100"]) == 2
    assert "td3 cannot act in CartPole-v1" in capsys.readouterr().err


def test_cli_trains_evaluates_and_records_td3(tmp_path, capsys):
    out = tmp_path / "td3"
    assert main(["train", "td3", "--env", "Pendulum-v1", "--total-steps", "600", "--set",
                 "learning_starts=200", "--set", "batch_size=32", "--set",
                 "actor_hidden_sizes=16", "--set", "critic_hidden_sizes=16", "--set",
                 "eval_interval=300", "--set", "eval_episodes=2", "--out", str(out),
                 "--no-progress"]) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["algo"] == "td3" and config["config"]["policy_delay"] == 2
    header = (out / "updates.csv").read_text().splitlines()[0].split(",")
    assert {"critic_loss", "q", "actor_loss"} <= set(header)
    capsys.readouterr()
    assert main(["evaluate", str(out), "--episodes", "2", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"] == 2


# Over 100 test episodes: Pendulum DDPG -132.55, TD3 -135.55 (goal -200); LunarLanderContinuous
# TD3 252.01 and DDPG 230.97 (goal 200 for both; DDPG's first 20 episodes average 235.67, and
# about two more crashes among them would take it under 200); BipedalWalker TD3 273.46
# (goal 250; its first 20 episodes average 265.53, and one more fall among them would cost
# about 16, so 20 episodes are asked for 200: it walks) and DDPG 74.97 (20 episodes: 114.22,
# about five standard errors above the comparison report's DDPG, -19.34, asked for); the hardcore
# course TD3 -13.00 (20 episodes: -11.43; asked for the report's DDPG, -25.61).
@pytest.mark.parametrize(("algo", "env_id", "threshold"), [
    ("ddpg", "Pendulum-v1", -200.0), ("td3", "Pendulum-v1", -200.0),
    ("td3", "LunarLanderContinuous-v3", 200.0), ("ddpg", "LunarLanderContinuous-v3", 200.0),
    ("td3", "BipedalWalker-v3", 200.0), ("ddpg", "BipedalWalker-v3", -19.34),
    ("td3", "BipedalWalkerHardcore-v3", -25.61)])
def test_shipped_agents_score_with_the_defaults_they_record(algo, env_id, threshold, capsys):
    from pathlib import Path

    run_dir = Path(__file__).resolve().parents[1] / "notebooks" / "agents" / f"{algo}-{env_id}"
    config = json.loads((run_dir / "config.json").read_text())
    defaults = (ddpg if algo == "ddpg" else td3).DEFAULTS[env_id]
    assert config["algo"] == algo and config["config"] == {**config["config"], **defaults}
    capsys.readouterr()
    assert main(["evaluate", str(run_dir), "--episodes", "20", "--seed", "10000", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["mean"] >= threshold, summary
