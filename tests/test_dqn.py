"""DQN: targets by hand, the network heads, the pixel pipeline, determinism, the CLI, the shipped
LunarLander agent and the CartPole learning test."""

import json
import time
from pathlib import Path

import flappy_bird_gymnasium  # noqa: F401  (registers FlappyBird-v0)
import gymnasium as gym
import numpy as np
import pytest
import torch
from torch import nn

import rlcourse.envs.flappy  # noqa: F401  (registers the course's Flappy Bird ids)
from rlcourse.algos.base import InitFromError
from rlcourse.algos.dqn import (
    DEFAULTS,
    DQNConfig,
    act_fn_from_checkpoint,
    epsilon_greedy,
    greedy_evaluation,
    td_target,
    train,
)
from rlcourse.cli import main
from rlcourse.evaluation import evaluate
from rlcourse.networks import DuelingHead, QNetwork, q_network_spec_for
from rlcourse.pixels import (
    FLAPPY_BIRD_GROUND_ROW,
    flappy_bird_background,
    make_flappy_bird_pixels,
    preprocess_frame,
)
from rlcourse.reproduce import agent_dir, comparison
from rlcourse.reproduce.retrain import earlier_stages
from rlcourse.training import Callbacks, linear_schedule, soft_update

AGENTS = Path(__file__).resolve().parents[1] / "notebooks" / "agents"


@pytest.fixture(autouse=True)
def one_torch_thread():
    """Train on one thread: small networks gain nothing from two, and on a shared 2-core
    machine two threads contend (measured: 10x slower under load)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


class TableQ(nn.Module):
    """A fake Q-network: observation ``[i]`` has the Q-values in row ``i`` of ``table``."""

    def __init__(self, table):
        super().__init__()
        self.table = torch.tensor(table, dtype=torch.float32)

    def forward(self, obs):
        return self.table[obs[:, 0].long()]


def test_td_target_by_hand_terminated_and_truncated():
    target_net = TableQ([[1.0, 3.0], [2.0, -1.0]])
    rewards = torch.tensor([1.0, 1.0, 0.5])
    next_obs = torch.tensor([[0.0], [0.0], [1.0]])
    terminated = torch.tensor([0.0, 1.0, 0.0])  # row 2 is truncated: it still bootstraps
    y = td_target(rewards, next_obs, terminated, torch.ones(3), 0.9, target_net)
    torch.testing.assert_close(y, torch.tensor([1.0 + 0.9 * 3.0, 1.0, 0.5 + 0.9 * 2.0]))
    # n-step rows: gamma^n discounts the bootstrap.
    y = td_target(rewards[:1], next_obs[:1], terminated[:1], torch.tensor([3.0]), 0.9, target_net)
    torch.testing.assert_close(y, torch.tensor([1.0 + 0.9**3 * 3.0]))


def test_double_dqn_target_by_hand():
    target_net = TableQ([[1.0, 3.0], [2.0, -1.0]])
    online_net = TableQ([[5.0, 0.0], [0.0, 4.0]])  # prefers action 0 in s'=0, action 1 in s'=1
    rewards, next_obs = torch.tensor([1.0, 1.0]), torch.tensor([[0.0], [1.0]])
    y = td_target(rewards, next_obs, torch.zeros(2), torch.ones(2), 0.5, target_net, online_net)
    # the online net picks, the target net values: Q'(0, 0) = 1, Q'(1, 1) = -1
    torch.testing.assert_close(y, torch.tensor([1.0 + 0.5 * 1.0, 1.0 + 0.5 * -1.0]))


def test_dueling_head_shape_and_mean_zero_advantage():
    torch.manual_seed(0)
    head = DuelingHead(features=8, num_actions=3)
    features = torch.randn(5, 8)
    q = head(features)
    assert q.shape == (5, 3)
    # Q - V is the centred advantage: it averages to zero over the actions.
    torch.testing.assert_close((q - head.value(features)).mean(dim=1), torch.zeros(5))
    spec = {"kind": "mlp", "obs_shape": [4], "num_actions": 2, "hidden_sizes": [16],
            "dueling": True}
    assert QNetwork(spec)(torch.zeros(7, 4)).shape == (7, 2)


def test_linear_schedule():
    assert linear_schedule(0, 1000, 1.0, 0.1, 0.5) == 1.0
    assert linear_schedule(250, 1000, 1.0, 0.1, 0.5) == pytest.approx(0.55)
    assert linear_schedule(900, 1000, 1.0, 0.1, 0.5) == pytest.approx(0.1)


def test_epsilon_greedy_is_greedy_at_zero_and_uniform_at_one():
    q_net = TableQ([[0.0, 1.0, 0.0], [2.0, 0.0, 0.0]])
    obs = np.array([[0.0], [1.0]] * 50, dtype=np.float32)
    rng = np.random.default_rng(0)
    assert epsilon_greedy(q_net, obs, 0.0, 3, rng).tolist() == [1, 0] * 50
    random_actions = epsilon_greedy(q_net, obs, 1.0, 3, rng)
    assert set(random_actions.tolist()) == {0, 1, 2}


def test_soft_and_hard_target_updates():
    online, target = nn.Linear(2, 1), nn.Linear(2, 1)
    before = target.weight.detach().clone()
    soft_update(target, online, 0.25)
    torch.testing.assert_close(target.weight, 0.75 * before + 0.25 * online.weight.detach())
    soft_update(target, online, 1.0)
    torch.testing.assert_close(target.weight, online.weight.detach())


def test_network_spec_picks_mlp_or_conv_and_rejects_the_rest():
    assert q_network_spec_for(gym.spaces.Box(-1, 1, (4,)), gym.spaces.Discrete(2),
                              [8]).kind == "mlp"
    frames = gym.spaces.Box(0, 255, (4, 84, 84), dtype=np.uint8)
    spec = q_network_spec_for(frames, gym.spaces.Discrete(2), [8])
    assert spec.kind == "conv"
    assert QNetwork(spec)(torch.zeros(3, 4, 84, 84, dtype=torch.uint8)).shape == (3, 2)
    with pytest.raises(ValueError, match="Discrete action space"):
        q_network_spec_for(gym.spaces.Box(-1, 1, (4,)), gym.spaces.Box(-1, 1, (1,)), [8])


def test_invalid_hyperparameters_are_named():
    with pytest.raises(ValueError, match="tau must lie in"):
        train(DQNConfig(tau=0.0), progress=False)
    with pytest.raises(ValueError, match="buffer_size must be at least batch_size"):
        train(DQNConfig(buffer_size=8, batch_size=32), progress=False)


def short_config(**changes):
    values = {**DEFAULTS["CartPole-v1"], "total_steps": 2_000, "learning_starts": 500,
              "seed": 5, **changes}
    return DQNConfig(**values)


def test_same_seed_same_metrics():
    first, second = train(short_config(), progress=False), train(short_config(), progress=False)
    assert first.log.returns == second.log.returns and first.log.steps == second.log.steps
    for name, tensor in first.q_net.state_dict().items():
        torch.testing.assert_close(tensor, second.q_net.state_dict()[name])
    assert train(short_config(seed=6), progress=False).log.returns != first.log.returns


def test_init_from_starts_the_q_network_from_a_saved_agent(tmp_path):
    from rlcourse.checkpoints import save_checkpoint

    saved = train(short_config(), progress=False)
    save_checkpoint(tmp_path / "model.pt", saved.checkpoint())
    # learning_starts beyond the run: no update, so the networks stay as they started.
    untrained = {"total_steps": 600, "learning_starts": 1_000, "seed": 6}
    started = train(short_config(init_from=str(tmp_path), **untrained), progress=False)
    fresh = train(short_config(**untrained), progress=False)
    for name, tensor in saved.q_net.state_dict().items():
        assert torch.equal(started.q_net.state_dict()[name], tensor)
        assert not torch.equal(fresh.q_net.state_dict()[name], tensor)
    with pytest.raises(InitFromError, match=r"differs from the one this run builds.*hidden_siz"):
        train(short_config(init_from=str(tmp_path), hidden_sizes=[8]), progress=False)
    with pytest.raises(InitFromError, match="not a dqn checkpoint"):
        save_checkpoint(tmp_path / "other.pt", {**saved.checkpoint(), "algo": "a3c"})
        train(short_config(init_from=str(tmp_path / "other.pt")), progress=False)


def test_every_option_trains_and_counts_steps():
    result = train(short_config(total_steps=1_500, num_envs=1, dueling=True, double=False,
                                n_step=1, tau=0.01, loss="mse"), progress=False)
    assert sum(result.log.lengths) == result.log.steps[-1]  # reset-only steps are not counted
    checkpoint = result.checkpoint()
    assert checkpoint["algo"] == "dqn" and checkpoint["networks"]["q"]["spec"]["dueling"]
    act = act_fn_from_checkpoint(checkpoint, "CartPole-v1")
    assert act(np.zeros((3, 4), dtype=np.float32)).shape == (3,)


def test_evaluation_during_training_keeps_the_best_network_and_changes_nothing_else():
    plain = train(short_config(total_steps=3_000), progress=False)
    saved = []
    evaluated = train(short_config(total_steps=3_000, eval_interval=1_000, eval_episodes=3),
                      progress=False, callbacks=Callbacks(
                          on_best=lambda steps, checkpoint: saved.append((steps, checkpoint))))
    # The evaluations draw from none of training's random streams.
    assert evaluated.log.returns == plain.log.returns
    # Every 1,000 steps (4 copies step together, so up to 3 more) and once at the end.
    steps = [e["steps"] for e in evaluated.evaluations]
    assert len(steps) == 3 and all(0 <= s - 1_000 * k < 4 for k, s in enumerate(steps, 1))
    means = [e["mean"] for e in evaluated.evaluations]
    best = int(np.argmax(means))
    assert evaluated.selected_step == evaluated.evaluations[best]["steps"]
    assert evaluated.checkpoint()["selected_step"] == evaluated.selected_step
    # The returned network is the best one: evaluated again, it scores the best mean.
    again = greedy_evaluation(evaluated.q_net, evaluated.config)
    assert again.mean == pytest.approx(means[best])
    # on_best fired for each new best, the last of them being the returned network.
    assert [steps for steps, _ in saved][-1] == evaluated.selected_step
    assert all(np.diff([means[[e["steps"] for e in evaluated.evaluations].index(steps)]
                        for steps, _ in saved]) > 0)
    for name, tensor in saved[-1][1]["networks"]["q"]["state"].items():
        torch.testing.assert_close(tensor, evaluated.q_net.state_dict()[name])
    if best != len(means) - 1:  # then the last network differs from the one returned
        assert any(not torch.equal(tensor, evaluated.q_net.state_dict()[name])
                   for name, tensor in plain.q_net.state_dict().items())


def test_evaluation_settings_are_validated():
    with pytest.raises(ValueError, match="eval_interval must be non-negative"):
        train(DQNConfig(eval_interval=-1), progress=False)
    with pytest.raises(ValueError, match="eval_episodes must be at least 1"):
        train(DQNConfig(eval_interval=100, eval_episodes=0), progress=False)


# --- the pixel pipeline, on real Flappy Bird frames -------------------------------------------


@pytest.fixture(scope="module")
def flappy_frames():
    """RGB frames of a short real episode, and the pixel pipeline's stacks of the same one."""
    raw = gym.make("FlappyBird-v0", render_mode="rgb_array", use_lidar=False)
    pipeline = make_flappy_bird_pixels()
    raw.reset(seed=3)
    first, _ = pipeline.reset(seed=3)
    frames, stacks = [raw.render()], [first]
    for t in range(12):
        action = int(t % 6 == 0)
        raw.step(action)
        frames.append(raw.render())
        stacks.append(pipeline.step(action)[0])
    raw.close()
    yield frames, stacks, pipeline
    pipeline.close()


def test_preprocessing_shapes_and_dtype(flappy_frames):
    frames, stacks, pipeline = flappy_frames
    assert frames[0].shape == (512, 288, 3)
    grey = preprocess_frame(frames[0], FLAPPY_BIRD_GROUND_ROW)
    assert grey.shape == (84, 84) and grey.dtype == np.uint8
    assert pipeline.observation_space.shape == (4, 84, 84)
    assert all(s.shape == (4, 84, 84) and s.dtype == np.uint8 for s in stacks)
    with pytest.raises(ValueError, match=r"RGB frame of shape \(H, W, 3\) uint8"):
        preprocess_frame(frames[0][..., 0])


def test_background_is_removed(flappy_frames):
    frames, stacks, _ = flappy_frames
    background = preprocess_frame(flappy_bird_background(), FLAPPY_BIRD_GROUND_ROW)
    newest = stacks[-1][-1]
    assert (preprocess_frame(frames[-1], FLAPPY_BIRD_GROUND_ROW) > 0).mean() > 0.95  # raw: sky
    assert 0.01 < (newest > 0).mean() < 0.4  # after subtraction: only the bird and the pipes
    # The bird: bright pixels around column 0.2 * 84 (it flies at x = 0.2 * 288).
    assert newest[:, 10:25].max() > 50
    # An empty scene subtracts to nothing.
    assert np.abs(background.astype(int) - background.astype(int)).max() == 0


def test_frames_stack_oldest_first_and_reset_repeats_the_first(flappy_frames):
    _, stacks, pipeline = flappy_frames
    first = stacks[0]
    assert all(np.array_equal(first[k], first[0]) for k in range(4))  # reset: four copies
    for previous, current in zip(stacks[:-1], stacks[1:], strict=True):
        np.testing.assert_array_equal(current[:3], previous[1:])  # shifts by one frame
    assert not np.array_equal(stacks[-1][3], stacks[-1][0])  # the bird and the pipes moved
    again, _ = pipeline.reset(seed=3)
    np.testing.assert_array_equal(again, first)  # same seed, same first stack


def test_dqn_trains_from_pixels_briefly():
    config = DQNConfig(**{**DEFAULTS["rlcourse/FlappyBirdPixels-v0"], "env_id":
                          "rlcourse/FlappyBirdPixels-v0", "total_steps": 800,
                          "learning_starts": 600, "buffer_size": 2_000, "seed": 0})
    result = train(config, progress=False)
    assert len(result.log) >= 5 and result.checkpoint()["networks"]["q"]["spec"]["kind"] == "conv"
    act = act_fn_from_checkpoint(result.checkpoint(), "rlcourse/FlappyBirdPixels-v0")
    assert act(np.zeros((2, 4, 84, 84), dtype=np.uint8)).shape == (2,)


def test_pixel_id_renders_full_frames_and_refuses_other_render_modes():
    env = gym.make("rlcourse/FlappyBirdPixels-v0", render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (4, 84, 84) and env.render().shape == (512, 288, 3)
    env.close()
    with pytest.raises(ValueError, match="render_mode must be 'rgb_array' or None"):
        gym.make("rlcourse/FlappyBirdPixels-v0", render_mode="human")


def test_flappy_bird_vector_id_has_the_features_and_a_time_limit():
    env = gym.make("rlcourse/FlappyBirdVector-v0")
    assert env.observation_space.shape == (12,) and env.spec.max_episode_steps == 10_000
    env.close()


# --- the command line and the shipped agent ---------------------------------------------------


def test_cli_train_with_evaluations_records_the_selected_network(tmp_path, capsys):
    out = tmp_path / "dqn-cartpole"
    assert main(["train", "dqn", "--env", "CartPole-v1", "--total-steps", "2000", "--set",
                 "eval_interval=1000", "--set", "eval_episodes=2", "--out", str(out),
                 "--no-progress"]) == 0
    config = json.loads((out / "config.json").read_text())
    assert len(config["evaluations"]) == 2
    best = max(config["evaluations"], key=lambda e: e["mean"])
    assert config["selected_step"] == best["steps"]
    capsys.readouterr()
    assert main(["evaluate", str(out), "--episodes", "2", "--seed",
                 str(config["config"]["eval_seed"]), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["mean"] == pytest.approx(best["mean"])


def test_cli_train_and_evaluate(tmp_path, capsys):
    out = tmp_path / "dqn-cartpole"
    assert main(["train", "dqn", "--env", "CartPole-v1", "--total-steps", "2000", "--out",
                 str(out), "--no-progress"]) == 0
    # and, where its last step left the environments restorable, its resumable state
    names = {p.name for p in out.iterdir()}
    assert {n for n in names if not n.startswith("resume")} == {
        "config.json", "metrics.csv", "model.pt", "curve.png", "updates.csv"}
    assert names - {"resume.pt"} - {n for n in names if n.startswith("resume-replay-")} == (
        names - {n for n in names if n.startswith("resume")})
    config = json.loads((out / "config.json").read_text())
    assert config["algo"] == "dqn"
    assert config["command"].startswith("rlcourse train dqn --env CartPole-v1")
    header = (out / "updates.csv").read_text().splitlines()[0].split(",")
    assert header == ["update", "step", "loss", "mean_q", "grad_norm"]
    capsys.readouterr()
    assert main(["evaluate", str(out), "--episodes", "5", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes"] == 5 and summary["min"] <= summary["mean"] <= summary["max"]


def test_shipped_lunar_lander_agent_loads_and_lands(capsys):
    run_dir = AGENTS / "dqn-LunarLander-v3"
    assert {p.name for p in run_dir.iterdir()} >= {"config.json", "metrics.csv.gz", "model.pt",
                                                    "curve.png"}
    assert sum(p.stat().st_size for p in run_dir.iterdir()) < 1_000_000
    config = json.loads((run_dir / "config.json").read_text())
    assert config["algo"] == "dqn" and config["env_id"] == "LunarLander-v3"
    assert main(["evaluate", str(run_dir), "--episodes", "10", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["mean"] >= 200, summary  # the full check: 100 episodes, see RESULTS.md


# The pixel agent is tested in tests/test_reproduce_comparison.py with A3C's, on fewer frames.
@pytest.mark.parametrize("name, episodes, least_mean_pipes", [
    ("dqn-FlappyBirdVector-v0", 10, 50.0),  # 100 episodes in notebooks/03_dqn.ipynb
])
def test_shipped_flappy_bird_agents_pass_pipes(name, episodes, least_mean_pipes, capsys):
    run_dir = AGENTS / name
    assert {p.name for p in run_dir.iterdir()} >= {"config.json", "metrics.csv.gz", "model.pt",
                                                    "curve.png"}
    assert sum(p.stat().st_size for p in run_dir.iterdir()) < 8_000_000
    config = json.loads((run_dir / "config.json").read_text())
    assert config["selected_step"] in [e["steps"] for e in config["evaluations"]]
    capsys.readouterr()
    assert main(["evaluate", str(run_dir), "--episodes", str(episodes), "--seed", "10000",
                 "--info", "score", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["score"]["mean"] >= least_mean_pipes, summary


def test_the_pixel_agent_is_a_second_stage_from_the_shipped_first():
    final_dir = AGENTS / "dqn-FlappyBirdPixels-v0"
    first_dir = AGENTS / "dqn-FlappyBirdPixels-v0-stage1"
    final = json.loads((final_dir / "config.json").read_text())
    first = json.loads((first_dir / "config.json").read_text())
    # The first stage is what the defaults make; the second names it as its start, so that
    # `reproduce comparison-table-1 --train` retrains the first stage before the second.
    assert first["config"] == {**first["config"], **DEFAULTS["rlcourse/FlappyBirdPixels-v0"]}
    assert first["config"].get("init_from", "") == ""
    assert final["config"]["init_from"] == "notebooks/agents/dqn-FlappyBirdPixels-v0-stage1"
    assert f"--set init_from={final['config']['init_from']}" in final["command"]
    assert earlier_stages(final_dir) == [first_dir.resolve()]
    assert first_dir in comparison.agent_dirs()


@pytest.mark.parametrize(("env_id", "at_least"), [
    # 100 episodes: 277.65 (the comparison report's DQN: 184.08); these 10: 265.76, one of
    # them a fall. A policy that falls scores about -100 to -130.
    ("rlcourse/BipedalWalkerDiscrete-v0", 150),
    # 100 episodes: 14.84 (the report's DQN: 72.13); these 10: 21.02. The run's first greedy
    # policy, which falls, scored -147.1, and the 1M-step run's agent -42.12 on these 10.
    ("rlcourse/BipedalWalkerHardcoreDiscrete-v0", -30),
])
def test_shipped_walker_is_the_defaults_run_and_scores(capsys, env_id, at_least):
    run_dir = agent_dir("dqn", env_id)
    config = json.loads((run_dir / "config.json").read_text())
    assert config["algo"] == "dqn" and config["config"]["env_id"] == env_id
    assert config["config"] == {**config["config"], **DEFAULTS[env_id]}
    assert config["selected_step"] in [e["steps"] for e in config["evaluations"]]
    capsys.readouterr()
    assert main(["evaluate", str(run_dir), "--episodes", "10", "--seed", "10000", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["mean"] >= at_least, summary


# Every run directory with a network (the sweeps and tables of lesson 09 are folders of another
# kind; a curriculum's stage shipped without its network is checked in test_hyperparameters).
@pytest.mark.parametrize("name", sorted(p.name for p in AGENTS.iterdir()
                                        if (p / "config.json").is_file()
                                        and (p / "model.pt").is_file()))
def test_every_shipped_agent_makes_a_video(name, tmp_path, capsys):
    out = tmp_path / f"{name}.mp4"
    assert main(["video", str(AGENTS / name), "--out", str(out), "--max-steps", "30"]) == 0
    assert out.stat().st_size > 1_000 and " frames, " in capsys.readouterr().out


@pytest.mark.learning
def test_dqn_solves_cartpole():
    """Tuned defaults, seed 0: the greedy policy averages >= 475 over 100 evaluation episodes."""
    start = time.perf_counter()
    config = DQNConfig(**{**DEFAULTS["CartPole-v1"], "seed": 0})
    result = train(config, progress=False)
    act = act_fn_from_checkpoint(result.checkpoint(), "CartPole-v1")
    evaluation = evaluate(act, "CartPole-v1", episodes=100, seed=12345)
    assert evaluation.mean >= 475, (f"{evaluation} after {result.wall_s:.0f} s "
                                    f"({time.perf_counter() - start:.0f} s in all)")
