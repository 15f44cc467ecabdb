"""Policy and value networks: shapes, distributions, rebuilding from a spec."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from rlcourse.networks import (
    ValueNetwork,
    build_policy,
    mlp,
    observation_to_tensor,
    policy_spec_for,
)


def test_categorical_policy_shapes_and_normalisation():
    spec = policy_spec_for(gym.spaces.Box(-1, 1, (4,)), gym.spaces.Discrete(3), [16])
    policy = build_policy(spec)
    obs = torch.randn(5, 4)
    dist = policy.distribution(obs)
    assert dist.probs.shape == (5, 3)
    torch.testing.assert_close(dist.probs.sum(-1), torch.ones(5))
    assert policy.act(obs).shape == (5,)
    assert dist.log_prob(policy.act(obs)).shape == (5,)
    assert torch.equal(policy.act(obs, deterministic=True), dist.probs.argmax(-1))


def test_gaussian_policy_log_prob_sums_over_action_dimensions():
    spec = policy_spec_for(gym.spaces.Box(-1, 1, (3,)), gym.spaces.Box(-2, 2, (2,)), [8])
    policy = build_policy(spec)
    obs, actions = torch.randn(6, 3), torch.randn(6, 2)
    log_prob = policy.distribution(obs).log_prob(actions)
    assert log_prob.shape == (6,)
    mean, std = policy.mean_net(obs), policy.log_std.exp()
    by_hand = (-((actions - mean) ** 2) / (2 * std**2) - torch.log(std)
               - 0.5 * np.log(2 * np.pi)).sum(-1)
    torch.testing.assert_close(log_prob, by_hand)
    torch.testing.assert_close(policy.act(obs, deterministic=True), mean)


def test_policy_rebuilds_from_its_plain_spec():
    spec = policy_spec_for(gym.spaces.Box(-1, 1, (4,)), gym.spaces.Discrete(2), [8, 8])
    policy = build_policy(spec)
    clone = build_policy(spec.to_dict())
    clone.load_state_dict(policy.state_dict())
    obs = torch.randn(3, 4)
    torch.testing.assert_close(clone.distribution(obs).logits, policy.distribution(obs).logits)


def test_discrete_observations_are_one_hot():
    got = observation_to_tensor(np.array([0, 2]), gym.spaces.Discrete(3))
    torch.testing.assert_close(got, torch.tensor([[1.0, 0, 0], [0, 0, 1.0]]))


def test_value_network_shape():
    assert ValueNetwork(4, [8])(torch.randn(7, 4)).shape == (7,)


def test_bad_inputs_are_clear_errors():
    with pytest.raises(ValueError, match="unsupported action space"):
        policy_spec_for(gym.spaces.Box(-1, 1, (4,)), gym.spaces.MultiBinary(3), [8])
    with pytest.raises(ValueError, match="activation must be one of"):
        mlp([4, 2], activation="sigmoid")
    with pytest.raises(ValueError, match="policy kind"):
        build_policy({"kind": "beta", "obs_dim": 1, "act_dim": 1})
