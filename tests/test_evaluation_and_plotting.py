"""Evaluation summaries, rolling means and curve plots."""

import numpy as np
import pytest

from rlcourse.evaluation import evaluate
from rlcourse.plotting import mean_and_std_on_grid, rolling_mean, save_learning_curve


def test_evaluate_summarises_each_episode_once():
    # Always pushing left fails CartPole within a handful of steps, deterministically per seed.
    result = evaluate(lambda obs: np.zeros(len(obs), dtype=np.int64), "CartPole-v1", episodes=10,
                      seed=3)
    assert result.episodes == len(result.returns) == 10
    assert result.min <= result.mean <= result.max < 20
    assert result.std == pytest.approx(float(np.std(result.returns)))
    again = evaluate(lambda obs: np.zeros(len(obs), dtype=np.int64), "CartPole-v1", episodes=10,
                     seed=3)
    assert again == result
    assert set(result.summary()) == {"mean", "std", "min", "max", "episodes"}


def test_evaluate_steps_only_the_episodes_still_running():
    batch_sizes, rng = [], np.random.default_rng(0)

    def random_policy(obs):
        batch_sizes.append(len(obs))
        return rng.integers(0, 2, size=len(obs))

    result = evaluate(random_policy, "CartPole-v1", episodes=8, seed=0)
    # Every CartPole step earns 1, so each return is its episode's length: the policy saw each
    # observation of each episode once, and never one from an episode that had ended.
    assert sum(batch_sizes) == sum(result.returns)
    assert batch_sizes[0] == 8 and batch_sizes == sorted(batch_sizes, reverse=True)
    assert len(batch_sizes) == result.max


def test_evaluate_reports_an_info_entry_per_episode():
    import rlcourse  # noqa: F401  (registers the Flappy Bird ids)

    # Never flapping, the bird falls to the ground before the first pipe: score 0.
    result = evaluate(lambda obs: np.zeros(len(obs), dtype=np.int64),
                      "rlcourse/FlappyBirdVector-v0", episodes=3, seed=0, info_key="score")
    assert result.info == (0.0, 0.0, 0.0)
    assert evaluate(lambda obs: np.zeros(len(obs), dtype=np.int64), "CartPole-v1",
                    episodes=2).info == ()


def test_evaluate_rejects_zero_episodes():
    with pytest.raises(ValueError, match="positive integer"):
        evaluate(lambda obs: obs, "CartPole-v1", episodes=0)


def test_rolling_mean_hand_computed():
    np.testing.assert_allclose(rolling_mean([1, 2, 3, 4], 2), [1.0, 1.5, 2.5, 3.5])
    np.testing.assert_allclose(rolling_mean([5.0], 100), [5.0])
    with pytest.raises(ValueError, match="window"):
        rolling_mean([1.0], 0)


def test_mean_and_std_over_seeds():
    grid = np.array([0.0, 1.0, 2.0])
    mean, std = mean_and_std_on_grid([([0, 2], [0, 2]), ([0, 2], [2, 4])], grid)
    np.testing.assert_allclose(mean, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(std, [1.0, 1.0, 1.0])


def test_save_learning_curve_writes_a_png(tmp_path):
    save_learning_curve([10, 20, 30], [1.0, 2.0, 3.0], tmp_path / "curve.png", title="t")
    assert (tmp_path / "curve.png").read_bytes()[:4] == b"\x89PNG"
