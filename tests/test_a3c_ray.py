"""A3C on Ray: a local Ray instance with 2 CPUs runs the workers as actors around a parameter
server and learns CartPole; the run directory is the same as with processes."""

import json
import os

import pytest

from rlcourse.algos import a3c
from rlcourse.algos.a3c import DEFAULTS, A3CConfig
from rlcourse.algos.a3c_ray import init_ray
from rlcourse.cli import main
from rlcourse.evaluation import evaluate

ray = pytest.importorskip("ray", reason="the distributed extra: pip install -e '.[distributed]'")


@pytest.fixture(scope="module")
def local_ray():
    init_ray(num_cpus=2)
    yield
    ray.shutdown()


def test_local_workers_run_at_the_callers_priority(local_ray):
    # Ray nices its workers by 15 unless told otherwise; on a busy machine they would starve.
    @ray.remote
    def niceness():
        return os.nice(0)

    assert ray.get(niceness.remote()) == os.nice(0)


def test_the_parameter_server_anneals_its_step_size_along_the_pushed_steps():
    import gymnasium as gym
    import numpy as np

    from rlcourse.algos.a3c_ray import ParameterServer
    from rlcourse.algos.on_policy import actor_critic_spec

    config = A3CConfig(total_steps=100, learning_rate=1e-3, anneal_lr=True,
                       hidden_sizes=[4], value_hidden_sizes=[4])
    env = gym.make("CartPole-v1")
    spec = actor_critic_spec(env.observation_space, env.action_space, config)
    server = ParameterServer(spec.to_dict(), config)
    gradients = [np.zeros(p.shape, np.float32) for p in server.model.parameters()]
    rates = []
    for _ in range(3):
        server.push(0, gradients, 40, [], {})
        rates.append(server.optimizer.param_groups[0]["lr"])
    assert rates == pytest.approx([1e-3, 6e-4, 2e-4])



def test_the_parameter_server_starts_from_init_froms_weights():
    import gymnasium as gym
    import numpy as np
    import torch

    from rlcourse.algos.a3c_ray import ParameterServer
    from rlcourse.algos.on_policy import actor_critic_spec
    from rlcourse.networks import ActorCritic

    config = A3CConfig(total_steps=100, hidden_sizes=[4], value_hidden_sizes=[4])
    env = gym.make("CartPole-v1")
    spec = actor_critic_spec(env.observation_space, env.action_space, config)
    torch.manual_seed(123)  # not the server's seed: a fresh network would differ
    saved = ActorCritic(spec).state_dict()
    server = ParameterServer(spec.to_dict(), config, None, saved)
    for value, expected in zip(server.parameters(), saved.values(), strict=True):
        assert np.array_equal(value, expected.numpy())
    fresh = ParameterServer(spec.to_dict(), config)
    assert not all(np.array_equal(a, b) for a, b in zip(fresh.parameters(),
                                                       server.parameters(), strict=True))

@pytest.mark.learning
def test_a3c_on_ray_learns_cartpole(local_ray):
    config = A3CConfig(**{**DEFAULTS["CartPole-v1"], "seed": 0, "workers": 2,
                          "backend": "ray"})
    result = a3c.train(config, progress=False)
    assert set(result.log.workers) == {0, 1} and result.updates.rows
    act = a3c.act_fn_from_checkpoint(result.checkpoint(), "CartPole-v1")
    score = evaluate(act, "CartPole-v1", episodes=100, seed=10_000)
    assert score.mean >= 475, score


def test_cli_writes_the_same_run_directory_on_ray(local_ray, tmp_path, capsys):
    out = tmp_path / "a3c-ray"
    assert main(["train", "a3c", "--env", "CartPole-v1", "--backend", "ray", "--workers", "2",
                 "--total-steps", "2000", "--set", "eval_interval=1000", "--set",
                 "eval_episodes=2", "--out", str(out), "--no-progress"]) == 0
    assert (out / "metrics.csv").read_text().splitlines()[0].endswith(",worker")
    config = json.loads((out / "config.json").read_text())
    assert config["config"]["backend"] == "ray" and config["selected_step"] is not None
    capsys.readouterr()
    assert main(["evaluate", str(out), "--episodes", "2", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"] == 2


def test_a_failing_ray_worker_stops_the_run(local_ray):
    def broken_update(local_model, global_model, optimizer, rollout, config):
        raise RuntimeError("a student's update raised")

    config = A3CConfig(total_steps=10_000, workers=2, backend="ray")
    with pytest.raises(a3c.WorkerError, match="a student's update raised"):
        a3c.train(config, progress=False, update_fn=broken_update)
