"""rlcourse/LapRacetrack-v0: the racetrack of "Implementation of Deep Reinforcement Learning
Algorithms on Racetrack Environment" on today's highway-env.

Pins the reward and the episode end on scripted drives, checks that the fast occupancy grid and
closest-lane search give exactly highway-env's results, and that the environment steps, renders
and runs in a subprocess vector env under ``VectorStepper``.
"""

import gymnasium as gym
import numpy as np
import pytest
from highway_env.road.road import RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle

import rlcourse  # noqa: F401  (registers the environments, headless rendering)
from rlcourse.envs.fast_occupancy import reference_observation
from rlcourse.envs.lap_racetrack import NEXT_SEGMENT, LapRacetrackEnv, build_track
from rlcourse.envs.vector import COURSE_ENVIRONMENTS, SLOW_ENVIRONMENTS, make_vector_env
from rlcourse.training import VectorStepper

ENV_ID = "rlcourse/LapRacetrack-v0"
ZERO = np.zeros(1, dtype=np.float32)


def mapped(raw: float) -> float:
    """The paper's map of the per-step reward from [-1, 2] to [0, 1]."""
    return (raw + 1.0) / 3.0


def make(other_vehicles=0, seed=0, **kwargs):
    env = gym.make(ENV_ID, other_vehicles=other_vehicles, **kwargs)
    env.reset(seed=seed)
    return env


def place(vehicle, lane_index, longitudinal, network):
    lane = network.get_lane(lane_index)
    vehicle.position = lane.position(longitudinal, 0)
    vehicle.heading = lane.heading_at(longitudinal)


# --- (1) registration, spaces, validation -------------------------------------------------------


def test_registered_with_a_200_step_time_limit():
    spec = gym.spec(ENV_ID)
    assert spec.max_episode_steps == 200
    assert ENV_ID in COURSE_ENVIRONMENTS and ENV_ID in SLOW_ENVIRONMENTS


@pytest.mark.parametrize("other_vehicles", [0, 3, 8])
def test_spaces_and_traffic(other_vehicles):
    env = make(other_vehicles)
    assert env.observation_space == gym.spaces.Box(-np.inf, np.inf, (2, 18, 18), np.float32)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (2, 18, 18) and obs.dtype == np.float32
    assert obs[0, 9, 9] == 1.0  # the ego car at the grid's centre
    road = env.unwrapped.road
    assert len(road.vehicles) == 1 + other_vehicles
    ego, others = road.vehicles[0], road.vehicles[1:]
    assert ego.lane_index == ("a", "b", 0) and ego.speed == 9 and ego.MAX_SPEED == 10
    assert np.allclose(ego.position, [42, 0])
    if others:
        # the slow car at the start of the first bend (the a-b / b-c junction)
        assert np.allclose(others[0].position, [100, 0]) and others[0].target_speed == 4
    assert all(isinstance(v, IDMVehicle) and v.speed == 4 for v in others)
    for i, a in enumerate(road.vehicles):
        for b in road.vehicles[i + 1:]:
            assert np.linalg.norm(a.position - b.position) >= 15


@pytest.mark.parametrize("bad", [1, 2, 10, -1, 3.5, True, "3", None])
def test_other_vehicles_is_validated(bad):
    with pytest.raises(ValueError, match=r"other_vehicles must be one of \(0, 3, 8\)"):
        LapRacetrackEnv(other_vehicles=bad)


def test_track_loops_round_nine_segments():
    network = build_track()
    segments = [(a, b) for a in network.graph for b in network.graph[a]]
    assert len(segments) == 9 and all(len(network.graph[a][b]) == 2 for a, b in segments)
    assert NEXT_SEGMENT[("i", "a")] == ("a", "b")
    for a, b in segments:
        for lane in network.graph[a][b]:
            assert lane.width == 5 and lane.speed_limit == 10
    assert np.allclose(network.get_lane(("c", "d", 0)).start, [120, -19])


# --- (2) reward and episode end on scripted drives -------------------------------------------


def test_straight_drive_reward_by_hand():
    # Zero steering from the start: the car moves 9 m/s * 0.2 s = 1.8 m a step along the
    # centre of lane ("a", "b", 0), 58 m long: lateral 0, action 0, subgoal (58 - 1.8 t) / 58.
    env = make(0)
    for t in range(1, 31):
        _, reward, terminated, truncated, info = env.step(ZERO)
        raw = 1.0 + 0.0 + (58.0 - 1.8 * t) / 58.0
        assert reward == pytest.approx(mapped(raw), abs=1e-9)
        assert reward == pytest.approx(1.0 - 0.6 * t / 58.0, abs=1e-9)
        assert info["rewards"]["lane_centering"] == pytest.approx(1.0)
        assert info["rewards"]["raw"] == pytest.approx(raw)
        assert info["segment"] == "a-b" and info["target_segment"] == "b-c"
        assert info["on_road"] and not (terminated or truncated)


def test_steering_reward_matches_the_formula():
    env = make(0)
    ego = env.unwrapped.vehicle
    for action in (0.5, -0.25, 0.1):
        _, reward, _, _, info = env.step(np.array([action], dtype=np.float32))
        s, lateral = ego.lane.local_coordinates(ego.position)
        length = ego.lane.length
        raw = 1 / (1 + 4 * lateral ** 2) - 0.3 * abs(action) + (length - s) / length
        assert info["rewards"]["action_penalty"] == pytest.approx(0.3 * abs(action))
        assert reward == pytest.approx(mapped(raw), abs=1e-6)
    # outside the action space: steered and penalised as the clipped action
    _, _, _, _, info = env.step(np.array([3.0], dtype=np.float32))
    assert info["rewards"]["action_penalty"] == pytest.approx(0.3)


def test_off_road_gives_the_minus_one_mapped_reward():
    env = make(0)
    env.step(ZERO)
    env.unwrapped.vehicle.position = np.array([70.0, 20.0])  # 12.5 m outside the straight
    _, reward, terminated, truncated, info = env.step(ZERO)
    assert not info["on_road"]
    assert info["rewards"]["raw"] == -1.0 and reward == 0.0
    assert not terminated and not truncated  # the paper's off-road limit never fires
    _, _, _, _, info = env.step(ZERO)
    assert info["offroad_steps"] == 2


def test_optional_offroad_limit_terminates():
    env = make(0, config={"offroad_limit": 2})
    env.step(ZERO)
    env.unwrapped.vehicle.position = np.array([70.0, 20.0])
    assert not env.step(ZERO)[2]
    assert env.step(ZERO)[2]  # second consecutive step off the road


def test_driving_straight_off_the_first_bend():
    env = make(0)
    rewards, on_road = [], []
    for _ in range(60):
        _, reward, terminated, _, info = env.step(ZERO)
        rewards.append(reward)
        on_road.append(info["on_road"])
        assert not terminated
    first_off = on_road.index(False)
    assert 30 < first_off < 60 and not any(on_road[first_off:])
    assert all(r == 0.0 for r in rewards[first_off:])
    assert all(r > 0 for r in rewards[:first_off])


def test_off_the_target_segment_gives_the_minus_one_mapped_reward():
    env = make(0)
    env.step(ZERO)  # current segment a-b, target b-c
    unwrapped = env.unwrapped
    lane = unwrapped.road.network.get_lane(("d", "e", 0))
    place(unwrapped.vehicle, ("d", "e", 0), lane.length / 2, unwrapped.road.network)
    _, reward, _, _, info = env.step(ZERO)
    assert info["on_road"] and not info["on_target_segment"]
    assert info["segment"] == "a-b" and reward == 0.0


def test_reaching_the_target_segment_moves_the_target_on():
    env = make(0)
    env.step(ZERO)
    unwrapped = env.unwrapped
    place(unwrapped.vehicle, ("b", "c", 0), 2.0, unwrapped.road.network)
    _, reward, _, _, info = env.step(ZERO)
    assert info["segment"] == "b-c" and info["target_segment"] == "c-d"
    assert info["on_target_segment"] and reward > 0.5


def test_collision_gives_minus_five_mapped_and_terminates():
    env = make(3)
    unwrapped = env.unwrapped
    road = unwrapped.road
    slow = IDMVehicle.make_on_lane(road, ("a", "b", 0), longitudinal=5.5, speed=4)
    road.vehicles[1:] = [slow]  # the slow car just in front of the ego car
    _, reward, terminated, truncated, info = env.step(ZERO)
    assert info["crashed"] and terminated and not truncated
    assert info["rewards"]["raw"] == -5.0
    assert reward == pytest.approx(mapped(-5.0)) == pytest.approx(-4.0 / 3.0)


def test_200_steps_truncate_and_never_terminate():
    env = make(0)
    for t in range(1, 201):
        _, _, terminated, truncated, _ = env.step(ZERO)
        assert not terminated
        assert truncated == (t == 200)
    assert not env.unwrapped._is_truncated()  # the limit is TimeLimit's, not the env's
    raw_env = LapRacetrackEnv(0)
    for _ in range(205):
        _, _, terminated, truncated, _ = raw_env.step(ZERO)
        assert not terminated and not truncated


# --- (3) the fast paths give highway-env's results exactly ------------------------------------


def _random_states(env, rng, count):
    """Yield after putting the ego car (and often the others) in a random state."""
    unwrapped = env.unwrapped
    network = unwrapped.road.network
    indexes = [(a, b, i) for a in network.graph for b in network.graph[a]
               for i in range(len(network.graph[a][b]))]
    ego = unwrapped.vehicle
    others = unwrapped.road.vehicles[1:]
    for k in range(count):
        kind = k % 4
        if kind == 0:  # anywhere round the track, on or off the road, any heading
            ego.position = rng.uniform([-20, -75], [150, 55])
            ego.heading = rng.uniform(-np.pi, np.pi)
        elif kind == 1:  # on a lane centre, along the lane: cell boundaries get hit exactly
            lane_index = indexes[rng.integers(len(indexes))]
            lane = network.get_lane(lane_index)
            s = float(rng.integers(0, int(lane.length) + 1))
            ego.position = lane.position(s, 0)
            ego.heading = lane.heading_at(s)
        elif kind == 2:  # grid-aligned world positions and right-angle headings
            ego.position = rng.integers([0, -60], [130, 40]).astype(float)
            ego.heading = float(rng.integers(-4, 5)) * np.pi / 2
        else:  # near a lane, slightly off centre and heading
            lane = network.get_lane(indexes[rng.integers(len(indexes))])
            s = rng.uniform(-10, lane.length + 10)
            ego.position = lane.position(s, rng.uniform(-6, 6))
            ego.heading = lane.heading_at(s) + rng.normal(0, 0.5)
        if k % 2 == 0:  # other cars around the ego car, some on the grid
            for v in others:
                v.position = ego.position + rng.uniform(-25, 25, size=2)
                v.heading = rng.uniform(-np.pi, np.pi)
        yield k


def test_fast_observation_is_highway_envs_over_random_states():
    env = make(8, seed=3)
    observation_type = env.unwrapped.observation_type
    rng = np.random.default_rng(0)
    for k in _random_states(env, rng, 1000):
        fast = observation_type.observe()
        slow = reference_observation(env)
        assert fast.dtype == slow.dtype == np.float32
        assert np.array_equal(fast, slow), f"state {k} differs"


def test_fast_observation_along_driven_episodes():
    env = make(8, seed=5)
    rng = np.random.default_rng(1)
    for _ in range(60):
        obs, _, terminated, truncated, _ = env.step(rng.uniform(-0.3, 0.3, 1).astype(np.float32))
        assert np.array_equal(obs, reference_observation(env))
        if terminated or truncated:
            env.reset()


def test_closest_lane_search_is_highway_envs():
    fast = build_track()
    rng = np.random.default_rng(2)
    for _ in range(3000):
        position = rng.uniform([-20, -75], [150, 55])
        heading = rng.uniform(-10, 10)
        assert fast.get_closest_lane_index(position, heading) == \
            RoadNetwork.get_closest_lane_index(fast, position, heading)
        assert fast.get_closest_lane_index(position) == \
            RoadNetwork.get_closest_lane_index(fast, position)
    slow = build_track(fast=False)
    lanes = [(fast.get_lane((a, b, i)), slow.get_lane((a, b, i)))
             for a in slow.graph for b in slow.graph[a] for i in range(2)]
    for position in rng.uniform([-20, -75], [150, 55], size=(300, 2)):
        for lean, stock in lanes:
            assert lean.local_coordinates(position) == stock.local_coordinates(position)


def test_fast_and_highway_env_versions_run_the_same_episode():
    fast, slow = make(8, seed=11), make(8, seed=11, fast=False)
    rng = np.random.default_rng(3)
    for _ in range(25):
        action = rng.uniform(-1, 1, 1).astype(np.float32)
        a, b = fast.step(action), slow.step(action)
        assert np.array_equal(a[0], b[0]) and a[1:4] == b[1:4]
        assert np.array_equal(fast.unwrapped.vehicle.position, slow.unwrapped.vehicle.position)


# --- (4) steps and renders headless ------------------------------------------------------------


def test_steps_and_renders_rgb_array():
    env = gym.make(ENV_ID, other_vehicles=3, render_mode="rgb_array")
    env.reset(seed=0)
    for _ in range(3):
        env.step(env.action_space.sample())
    frame = env.render()
    env.close()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.std() > 0


# --- (5) subprocess vector env --------------------------------------------------------------------


def test_vectorization_mode_is_chosen_and_validated():
    with pytest.raises(ValueError, match="vectorization must be"):
        make_vector_env(ENV_ID, 2, vectorization="threads")
    envs = make_vector_env(ENV_ID, 1, env_kwargs={"other_vehicles": 8})
    assert isinstance(envs, gym.vector.SyncVectorEnv)
    assert envs.envs[0].unwrapped.config["other_vehicles"] == 8
    envs.close()
    envs = make_vector_env("CartPole-v1", 2)  # other environments keep their mode
    assert not isinstance(envs, gym.vector.AsyncVectorEnv)
    envs.close()


def test_async_vector_env_with_vector_stepper_across_an_episode_end():
    # a 20-step limit (through env_kwargs, as the other trainers' tests do) keeps this short
    envs = make_vector_env(ENV_ID, 2, env_kwargs={"other_vehicles": 3, "max_episode_steps": 20})
    try:
        assert isinstance(envs, gym.vector.AsyncVectorEnv)
        assert [c["other_vehicles"] for c in envs.get_attr("config")] == [3, 3]
        stepper = VectorStepper(envs, seed=0, obs_dtype=np.float32)
        ended_at = None
        for t in range(1, 26):
            step = stepper.step(np.zeros((2, 1), dtype=np.float32))
            assert step.next_obs.shape == (2, 2, 18, 18) and step.next_obs.dtype == np.float32
            if step.ended.any() and ended_at is None:
                ended_at = t
                assert step.truncated.all() and not step.terminated.any()
            if ended_at is not None and t == ended_at + 1:
                assert not step.valid.any()  # the autoreset step: actions ignored
            if ended_at is not None and t > ended_at + 1:
                assert step.valid.all()
        assert ended_at == 20
        assert stepper.log.lengths == [20, 20]
        assert stepper.log.returns[0] == pytest.approx(stepper.log.returns[1])  # same drive
        assert stepper.steps == 2 * 20 + 2 * (25 - 21)
    finally:
        envs.close()
