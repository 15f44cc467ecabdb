"""The shared trainer pieces: the vector-env stepper, schedules, Polyak averaging, keep-best,
the update log, config validation, the checkpoint shape and the new network heads."""

from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import pytest
import torch

from rlcourse.algos.base import make_checkpoint, network_entry, upgrade_checkpoint
from rlcourse.algos.registry import act_fn_from_checkpoint, check_action_space, get_algorithm
from rlcourse.envs.vector import make_vector_env
from rlcourse.networks import (
    DeterministicActor,
    DeterministicActorSpec,
    QCritic,
    QNetwork,
    observation_dim,
    observation_to_tensor,
    q_network_spec_for,
)
from rlcourse.plotting import plot_updates
from rlcourse.training import (
    KeepBest,
    UpdateLog,
    VectorStepper,
    annealed,
    check_settings,
    explained_variance,
    linear_schedule,
    soft_update,
)


def test_stepper_hides_reset_steps_and_keeps_the_final_observation_of_a_truncated_episode():
    envs = make_vector_env("CartPole-v1", 3, env_kwargs={"max_episode_steps": 5})
    stepper = VectorStepper(envs, seed=0, obs_dtype=np.float32)
    rows = [stepper.step(np.zeros(3, dtype=np.int64)) for _ in range(12)]
    stepper.close()
    # Pushing left every step: episodes last 5 steps (truncated) unless they fall first.
    for t, row in enumerate(rows):
        if t in (5, 11):
            assert not row.valid.any()  # each copy only resets here
        else:
            assert row.valid.all()
        if t < 5:  # a valid row's next_obs is the state after the action, also at the end
            np.testing.assert_array_equal(row.next_obs, rows[t + 1].obs)
    assert rows[4].truncated.all() and not rows[4].terminated.any()
    assert not rows[5].truncated.any() and not rows[5].ended.any()
    # The reset obs differs from the final obs the truncated step returned.
    assert not np.array_equal(rows[5].next_obs, rows[4].next_obs)
    assert stepper.steps == 3 * 10
    assert stepper.log.lengths[:3] == [5, 5, 5] and stepper.log.steps[:3] == [15, 15, 15]
    assert rows[0].obs.dtype == np.float32


def test_schedules_and_polyak_averaging():
    assert linear_schedule(0, 1000, 1.0, 0.1, 0.5) == 1.0
    assert linear_schedule(250, 1000, 1.0, 0.1, 0.5) == pytest.approx(0.55)
    assert linear_schedule(900, 1000, 1.0, 0.1, 0.5) == pytest.approx(0.1)
    assert linear_schedule(5, 10, 1.0, 0.0, 0.0) == 0.0
    assert annealed(1e-3, 250, 1000) == pytest.approx(7.5e-4)
    assert annealed(1e-3, 2000, 1000) == 0.0
    online, target = torch.nn.Linear(2, 1), torch.nn.Linear(2, 1)
    before = target.weight.detach().clone()
    soft_update(target, online, 0.25)
    torch.testing.assert_close(target.weight, 0.75 * before + 0.25 * online.weight.detach())
    with pytest.raises(ValueError, match=r"tau must lie in \(0, 1\]"):
        soft_update(target, online, 0.0)


def test_keep_best_evaluates_on_schedule_and_keeps_the_earliest_best():
    scores = iter([1.0, 3.0, 3.0, 2.0])
    state = {"w": torch.zeros(1)}

    @dataclass
    class Score:
        mean: float
        std: float = 0.0

    saved, histories = [], []
    keep = KeepBest(100, 400, evaluate=lambda: Score(next(scores)), state=lambda: state,
                    on_best=lambda steps, kept: saved.append((steps, kept["w"].item())),
                    on_evaluation=histories.append)
    for steps in range(0, 401, 10):
        state["w"] += 1
        keep.maybe_evaluate(steps)
    best = keep.finish(400)
    assert [e["steps"] for e in keep.evaluations] == [100, 200, 300, 400]
    # Every evaluation reports the history so far, each time a copy of its own.
    assert [[e["mean"] for e in history] for history in histories] == [
        [1.0], [1.0, 3.0], [1.0, 3.0, 3.0], [1.0, 3.0, 3.0, 2.0]]
    assert keep.best_step == 200 and best["w"].item() == saved[-1][1]  # a copy, not a view
    assert [s for s, _ in saved] == [100, 200]
    assert KeepBest(0, 10, evaluate=None, state=None).finish(10) is None


def test_update_log_averages_every_k_updates_and_writes_csv():
    log = UpdateLog(every=2)
    for i in range(5):
        log.add(step=10 * i, metrics={"loss": float(i), "entropy": 1.0})
    assert [row["update"] for row in log.rows] == [2, 4]  # the fifth is still pending
    assert log.column("loss") == [0.5, 2.5]
    lines = log.to_csv().splitlines()
    assert lines[0] == "update,step,loss,entropy" and lines[1] == "2,10,0.5,1"


def test_updates_plot_reads_the_csv_and_names_unknown_columns(tmp_path):
    log = UpdateLog()
    for i in range(30):
        log.add(i, {"loss": 1.0 / (i + 1), "mean_q": float(i)})
    path = tmp_path / "updates.csv"
    path.write_text(log.to_csv())
    figure = plot_updates(path)
    assert [ax.get_title() for ax in figure.axes] == ["loss", "mean_q"]
    with pytest.raises(ValueError, match="has no column 'entropy'; it has: loss, mean_q"):
        plot_updates(path, ["entropy"])


def test_a_compressed_updates_log_reads_as_the_csv_did(tmp_path):
    import gzip

    from rlcourse.runs import compress_log

    log = UpdateLog()
    for i in range(300):
        log.add(i, {"loss": 1.0 / (i + 1), "mean_q": float(i)})
    text = log.to_csv()
    before = plot_updates(_written(tmp_path / "a", text))
    saved = compress_log(tmp_path / "a")
    assert not (tmp_path / "a" / "updates.csv").exists() and saved > 0
    packed = (tmp_path / "a" / "updates.csv.gz").read_bytes()
    assert gzip.decompress(packed).decode() == text
    assert len(packed) + saved == len(text.encode())
    compress_log(_written(tmp_path / "b", text).parent)  # the same log, the same bytes
    assert (tmp_path / "b" / "updates.csv.gz").read_bytes() == packed
    # The run's path to updates.csv still plots it, from the .gz left in its place.
    after = plot_updates(tmp_path / "a" / "updates.csv")
    for old_ax, new_ax in zip(before.axes, after.axes, strict=True):
        assert old_ax.get_title() == new_ax.get_title()
        np.testing.assert_array_equal(old_ax.lines[0].get_ydata(), new_ax.lines[0].get_ydata())
    with pytest.raises(FileNotFoundError, match="no updates.csv in"):
        compress_log(tmp_path / "a")
    with pytest.raises(ValueError, match="compresses a run's metrics.csv or updates.csv, not "
                                         "'config.json'"):
        compress_log(tmp_path / "a", "config.json")


def test_a_compressed_metrics_log_reads_as_the_csv_did(tmp_path):
    from rlcourse.runs import EpisodeLog, compress_log, read_metrics

    log = EpisodeLog()
    for i in range(50):
        log.add(step=10 * (i + 1), episode_return=float(i) / 3, length=10, wall_s=0.5 * i)
    (tmp_path / "metrics.csv").write_text(log.to_csv())
    before = read_metrics(tmp_path)
    assert before["return"][:2] == [0.0, pytest.approx(1 / 3, rel=1e-5)]
    assert compress_log(tmp_path, "metrics.csv") > 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.csv.gz"]
    assert read_metrics(tmp_path) == before
    (tmp_path / "metrics.csv.gz").unlink()
    with pytest.raises(FileNotFoundError, match="no metrics.csv in"):
        read_metrics(tmp_path)


def test_the_compress_logs_tool_compresses_run_directories_and_sweep_folders(tmp_path, capsys):
    from rlcourse.runs import read_metrics
    from rlcourse.tools.compress_logs import main as compress_logs

    shipped, sweep = tmp_path / "dqn-X", tmp_path / "comparison-X"
    for run_dir in (shipped, sweep / "ppo-seed0", sweep / "ppo-seed1"):
        run_dir.mkdir(parents=True)
        (run_dir / "config.json").write_text("{}")
        (run_dir / "metrics.csv").write_text(
            "step,episode,return,length,wall_s\n" + "".join(
                f"{10 * i},{i},{i / 7:.6g},10,{i:.3f}\n" for i in range(1, 200)))
    (shipped / "updates.csv").write_text("update,step,loss\n" + "1,10,0.5\n" * 100)
    before = read_metrics(sweep / "ppo-seed1")
    assert compress_logs([str(shipped), str(sweep)]) == 0
    out = capsys.readouterr().out
    assert f"{shipped}: metrics.csv, updates.csv compressed" in out
    assert f"{sweep / 'ppo-seed0'}: metrics.csv compressed" in out
    assert sorted(p.name for p in shipped.iterdir()) == ["config.json", "metrics.csv.gz",
                                                         "updates.csv.gz"]
    assert read_metrics(sweep / "ppo-seed1") == before
    assert compress_logs([str(shipped)]) == 0  # nothing left to compress: nothing changes
    assert capsys.readouterr().out == "0 bytes saved in all\n"
    with pytest.raises(SystemExit):
        compress_logs([str(shipped / "config.json")])
    assert "is not a folder: give run directories or folders of them" in capsys.readouterr().err


def _written(folder, text):
    folder.mkdir()
    (folder / "updates.csv").write_text(text)
    return folder / "updates.csv"


def test_explained_variance():
    targets = torch.tensor([1.0, 2.0, 3.0, 4.0])
    assert explained_variance(targets, targets) == 1.0
    assert explained_variance(torch.full((4,), 2.5), targets) == pytest.approx(0.0)
    assert np.isnan(explained_variance(targets, torch.ones(4)))


def test_check_settings_names_the_first_failure():
    @dataclass
    class Settings:
        lr: float = -1.0

    with pytest.raises(ValueError, match=r"^lr must be positive \(got lr=-1.0\)$"):
        check_settings(Settings(), [(True, "fine"), (False, "lr must be positive")])


def test_old_checkpoints_are_upgraded_and_the_new_shape_is_checked():
    state = QNetwork(q_network_spec_for(gym.spaces.Box(-1, 1, (4,)), gym.spaces.Discrete(2),
                                        [8])).state_dict()
    spec = q_network_spec_for(gym.spaces.Box(-1, 1, (4,)), gym.spaces.Discrete(2), [8]).to_dict()
    old = {"algo": "dqn", "network_spec": spec, "q_state": state, "config": {},
           "selected_step": 5}
    new = upgrade_checkpoint(old)
    assert new == make_checkpoint("dqn", {}, {"q": (spec, state)}, 5)
    assert act_fn_from_checkpoint(old, "CartPole-v1")(np.zeros((2, 4))).shape == (2,)
    with pytest.raises(ValueError, match="not a reinforce checkpoint"):
        network_entry(new, "policy", "reinforce")
    with pytest.raises(ValueError, match="holds no 'target' network"):
        network_entry(new, "target", "dqn")
    with pytest.raises(ValueError, match="not an rlcourse checkpoint"):
        upgrade_checkpoint({"weights": 1})


def test_an_algorithm_refuses_an_action_space_it_cannot_act_in():
    with pytest.raises(ValueError, match="algorithms for box actions: reinforce"):
        check_action_space(get_algorithm("dqn"), "Pendulum-v1", gym.spaces.Box(-2, 2, (1,)))
    check_action_space(get_algorithm("reinforce"), "Pendulum-v1", gym.spaces.Box(-2, 2, (1,)))


def test_any_box_observation_is_flattened():
    grid = gym.spaces.Box(0, 1, (2, 12, 12))
    assert observation_dim(grid) == 288
    assert observation_to_tensor(np.zeros((5, 2, 12, 12)), grid).shape == (5, 288)
    q_net = QNetwork(q_network_spec_for(grid, gym.spaces.Discrete(3), [16]))
    assert q_net(torch.zeros(5, 2, 12, 12)).shape == (5, 3)


def test_critic_and_deterministic_actor():
    torch.manual_seed(0)
    actor = DeterministicActor(DeterministicActorSpec(3, [-2.0, 0.0], [2.0, 1.0], [16]))
    actions = actor(torch.randn(100, 3) * 50)  # large inputs saturate the tanh
    assert actions.shape == (100, 2)
    assert bool((actions[:, 0] >= -2).all() and (actions[:, 0] <= 2).all())
    assert bool((actions[:, 1] >= 0).all() and (actions[:, 1] <= 1).all())
    middle = DeterministicActor(actor.spec)
    torch.nn.init.zeros_(middle.net[-1].weight)
    torch.nn.init.zeros_(middle.net[-1].bias)
    torch.testing.assert_close(middle(torch.randn(4, 3)), torch.tensor([[0.0, 0.5]] * 4))
    critic = QCritic(3, 2, [16])
    obs, act = torch.randn(7, 3), torch.randn(7, 2, requires_grad=True)
    values = critic(obs, act)
    assert values.shape == (7,)
    values.sum().backward()
    assert act.grad is not None and act.grad.abs().sum() > 0  # grad_a Q for the actor
    with pytest.raises(ValueError, match="high > low"):
        DeterministicActor(DeterministicActorSpec(3, [1.0], [1.0], [8]))


def test_running_mean_std_matches_the_moments_of_everything_seen():
    from rlcourse.training import RunningMeanStd

    rng = np.random.default_rng(0)
    batches = [rng.normal(3.0, 2.0, size=(n, 2)) for n in (1, 7, 50, 3)]
    normalizer = RunningMeanStd((2,))
    for batch in batches:
        normalizer.update(batch)
    everything = np.concatenate(batches)
    np.testing.assert_allclose(normalizer.mean, everything.mean(0), rtol=1e-4)
    np.testing.assert_allclose(normalizer.var, everything.var(0), rtol=1e-3)
    again = RunningMeanStd.from_state_dict(normalizer.state_dict())
    np.testing.assert_array_equal(again.normalize(everything), normalizer.normalize(everything))
    assert np.abs(normalizer.normalize(np.full((1, 2), 1e9))).max() == normalizer.clip
    with pytest.raises(ValueError, match=r"batch must have shape \(B, \(2,\)\)"):
        normalizer.update(np.zeros((3, 5)))


def test_keep_best_says_stop_at_the_target_and_does_not_evaluate_twice():
    @dataclass
    class Score:
        mean: float
        std: float = 0.0

    scores = iter([10.0, 500.0])
    keep = KeepBest(100, 1_000, evaluate=lambda: Score(next(scores)), state=lambda: {},
                    stop_return=500.0)
    keep.maybe_evaluate(100)
    assert not keep.should_stop
    keep.maybe_evaluate(200)
    assert keep.should_stop and keep.best_step == 200
    keep.finish(200)  # the network at 200 was just evaluated: no third evaluation
    assert [e["steps"] for e in keep.evaluations] == [100, 200]
