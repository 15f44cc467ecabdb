r"""The racetrack of "Implementation of Deep Reinforcement Learning Algorithms on Racetrack
Environment", on today's highway-env, as ``rlcourse/LapRacetrack-v0``.

The paper did not use highway-env's stock ``racetrack-v0``: its code (the repository
aniketmpatil/RL-Highway-Env-Project, ``racetrack_env.py`` and ``config/params.yaml``, written for
highway-env 1.4) defines its own track, reward and episode end. This module reimplements those
facts on highway-env 1.12.2's ``AbstractEnv``.

Track
-----
A closed two-lane loop of nine road segments (``TRACK`` below), in driving order: ``a-b`` a 58 m
straight; ``b-c`` a left bend (lane radii 20 and 25 m); ``c-d`` an 11 m straight; ``d-e`` a
hairpin (radii 15/20 m); ``e-f`` a right bend (radii 20/15 m); ``f-g`` a 28 m diagonal straight;
``g-h`` and ``h-i`` one long bend in two segments (radii 25/30 m); ``i-a`` a short bend (radii
23.5/18.5 m) back to the start. Every lane is 5 m wide with speed limit 10 m/s. It is highway-env's
stock racetrack except for segment ``c-d``, which starts at y = -19 (stock: -20).

Vehicles
--------
* Ego car: on lane 0 of segment ``a-b`` at its start, heading along it, speed 9 m/s, maximum
  10 m/s. Its speed is not controlled (the paper's ``num_actions = 1``): it stays 9 m/s.
* ``other_vehicles`` (0, 3 or 8): one slow IDM car (speed 4 m/s) at the start of the first bend
  (lane 0 of ``b-c`` at s = 0, the end of the ``a-b`` straight), then IDM cars at speed 4 on a
  random lane at a random longitudinal position, redrawn whenever one would be within 15 m of a
  car already placed.

Observation and action
----------------------
* Occupancy grid over ``[-18, 18] x [-18, 18]`` m in 2 m cells (18 x 18), aligned to the car's
  axes, features ``presence`` and ``on_road``: a ``Box`` of shape ``(2, 18, 18)``, float32. The
  grid is computed by ``rlcourse.envs.fast_occupancy.FastOccupancyGridObservation``, whose output
  is identical to highway-env's ``OccupancyGridObservation`` (``fast=False`` uses highway-env's
  own, many times slower).
* Action: ``Box(-1, 1, (1,))``, steering only; highway-env's ``ContinuousAction`` clips it to
  ``[-1, 1]`` and maps it linearly to a steering angle ``delta = a * pi / 4`` in
  ``[-pi/4, pi/4]``.
* Simulation at 15 Hz, policy at 5 Hz: each step holds the steering for 3 simulation frames
  (0.2 s).

Reward
------
With ``(s, l)`` the car's longitudinal and lateral coordinates on its current lane (of length
``L``), ``a`` the action, the per-step reward before mapping is

.. math::

    r = \frac{1}{1 + 4 l^2} \;-\; 0.3\,|a| \;+\; \frac{L - s}{L},

replaced by :math:`r = -1` when the car is off the road or off the current target segment,
and by :math:`r = -5` on a collision. It is then mapped linearly from ``[-1, 2]`` to ``[0, 1]``:

.. math::

    R = (r + 1) / 3,

so an off-road step is worth 0, a collision -4/3, and a perfect step at most 1 (a 200-step
episode about 200, in practice less since the subgoal term averages about 1/2).

*Target segment*: the first step takes the car's segment as the current one and the next
segment round the loop as the target; whenever the car's lane is on the target segment, that
becomes the current one and its successor the target. The step is "off the current target
segment" when the closest lane to the car's position (ignoring its heading) is not on the
current segment. The "subgoal" term ``(L - s) / L`` is 1 at the start of each segment and 0 at
its end (their comment calls it a reward for reducing the distance to the subgoal; as written it
is larger the *less* of the segment has been driven).

Episode end
-----------
The episode terminates on a collision. It is truncated after 200 steps (40 s) by Gymnasium's
``TimeLimit`` (``max_episode_steps=200`` in the registration); the environment itself never ends
an episode for time.

Do the paper's lap-goal and off-road-limit endings fire?
---------------------------------------------------------
No, neither ever fires as written. Their ``_is_terminal`` is ``crashed or _is_goal() or
steps >= duration or offroad_counter == offroad_threshold``:

* ``_is_goal`` returns ``vehicle.on_road and vehicle.lane_index[:2] == ["i", "a"]``. A lane
  index is a tuple and slicing a tuple gives a tuple; in Python a tuple never equals a list
  (``("i", "a") == ["i", "a"]`` is ``False``), so the lap goal is always ``False``.
* ``offroad_counter`` starts at 0 at every reset and is only ever incremented (off road) or reset
  to 0 (on road), so it is never negative; the threshold is ``-1`` (``--offroad_thres`` defaults
  to -1 in ``main.py``, ``offroad_thresh: -1`` in ``config/params.yaml``; ``train.sh`` does not
  set it), so ``offroad_counter == -1`` is never true.

So their episodes end on a collision or at ``steps >= 200`` (in highway-env 1.4 ``steps`` counts
policy steps: one ``self.steps += 1`` per ``step``), which is what this module does.
``config["offroad_limit"]`` (default ``None``) can switch on the ending the off-road counter was
meant for: terminate after that many consecutive off-road steps.

Where we differ from the paper's code and why
---------------------------------------------
* **Time limit as a truncation.** Theirs returns ``done=True`` at 200 steps, indistinguishable
  from a crash, so bootstrapping learners treat a time-out as a terminal state. Here it is a
  truncation from ``TimeLimit`` (``terminated=False, truncated=True``), as Gymnasium intends.
* **Random numbers from the environment's seed.** Theirs draws the other cars' longitudinal
  positions (and the ego lane when ``random_lane`` is on) from NumPy's *global* generator, so
  ``reset(seed=...)`` does not make episodes repeatable; here every draw uses ``self.np_random``.
  The draws therefore differ from theirs even for the same seed (theirs cannot be reproduced).
* **The action penalty uses the action as applied**, ``0.3 |clip(a, -1, 1)|``. Theirs penalises
  the raw action; the two agree for any action in the action space, and an agent sending, say,
  ``a = 3`` gets the same steering as ``a = 1`` and here the same penalty.
* **Today's highway-env.** 1.12.2 picks a vehicle's current lane with its heading as well as its
  position (``get_closest_lane_index(position, heading)``); the "off the target segment" test
  uses the closest lane by position alone, as theirs does. ``time``/``steps`` swapped meanings
  since 1.4 (``steps`` now counts simulation frames), which is one reason the time limit is left
  to ``TimeLimit``. The road network is built once per environment and reused across resets (it
  never changes), so the fast grid can cache its lanes.
* **Observation speed.** The fast grid (see ``fast_occupancy``) gives the same observations as
  highway-env's occupancy grid; only the time per step differs.
* **Rendering** uses a 600 x 600 window (theirs 1000 x 1000); it does not affect the task.
* Their config switches for a grayscale-image observation and a throttle action
  (``obs_dim``, ``num_actions = 2``) and ``all_random`` (no slow car) are not reproduced: the
  paper's runs use the occupancy grid, steering only, and the slow car.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from highway_env import utils
from highway_env.envs.common.abstract import AbstractEnv
from highway_env.road.lane import CircularLane, LineType, StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle

from rlcourse.envs.fast_occupancy import (
    ARC_TYPES,
    LINE_TYPES,
    FastOccupancyGridObservation,
    LeanCircularLane,
)

OTHER_VEHICLES_CHOICES = (0, 3, 8)
"""The numbers of other cars the course's version accepts."""

_C, _S, _N = LineType.CONTINUOUS, LineType.STRIPED, LineType.NONE

TRACK: tuple[tuple[str, str, list[tuple[Any, ...]]], ...] = (
    # (from, to, [lane 0, lane 1]); a straight lane is ("line", start, end, line types),
    # an arc is ("arc", centre, radius, start and end phase [deg], clockwise, line types).
    ("a", "b", [("line", (42, 0), (100, 0), (_C, _S)),
                ("line", (42, 5), (100, 5), (_S, _C))]),
    ("b", "c", [("arc", (100, -20), 20, 90, -1, False, (_C, _N)),
                ("arc", (100, -20), 25, 90, -1, False, (_S, _C))]),
    ("c", "d", [("line", (120, -19), (120, -30), (_C, _N)),
                ("line", (125, -19), (125, -30), (_S, _C))]),
    ("d", "e", [("arc", (105, -30), 15, 0, -181, False, (_C, _N)),
                ("arc", (105, -30), 20, 0, -181, False, (_S, _C))]),
    ("e", "f", [("arc", (70, -30), 20, 0, 136, True, (_C, _S)),
                ("arc", (70, -30), 15, 0, 137, True, (_N, _C))]),
    ("f", "g", [("line", (55.7, -15.7), (35.7, -35.7), (_C, _N)),
                ("line", (59.3934, -19.2), (39.3934, -39.2), (_S, _C))]),
    ("g", "h", [("arc", (18.1, -18.1), 25, 315, 170, False, (_C, _N)),
                ("arc", (18.1, -18.1), 30, 315, 165, False, (_S, _C))]),
    ("h", "i", [("arc", (18.1, -18.1), 25, 170, 56, False, (_C, _N)),
                ("arc", (18.1, -18.1), 30, 170, 58, False, (_S, _C))]),
    ("i", "a", [("arc", (43.2, 23.4), 23.5, 240, 270, True, (_C, _S)),
                ("arc", (43.2, 23.4), 18.5, 238, 268, True, (_N, _C))]),
)
"""The paper's track: nine two-lane segments, 5 m lanes, speed limit 10 m/s."""

NEXT_SEGMENT = {(TRACK[k][0], TRACK[k][1]): (TRACK[(k + 1) % len(TRACK)][0],
                                             TRACK[(k + 1) % len(TRACK)][1])
                for k in range(len(TRACK))}
"""Each segment's successor round the loop (``("a", "b") -> ("b", "c")``, ...,
``("i", "a") -> ("a", "b")``)."""

LANE_WIDTH = 5.0
SPEED_LIMIT = 10.0


CLOSEST_LANE_TOLERANCE = 1e-9
"""Closest-lane searches whose best two distances are this close are redone by highway-env."""


class TrackNetwork(RoadNetwork):
    """A ``RoadNetwork`` whose closest-lane search is vectorised over the lanes.

    Every vehicle calls ``get_closest_lane_index(position, heading)`` once per simulation frame;
    highway-env loops over the 18 lanes in Python, which took about half of a step with 8 other
    cars. This evaluates the same distance (``|lateral| + max(s - L, 0) + max(-s, 0)`` plus, with a
    heading, ``|wrap_to_pi(heading - lane heading at s)|``) for all straight and circular lanes at
    once. Whole-array arithmetic may differ from highway-env's scalar one in the last bit, which
    can only change the answer when the two smallest distances are within rounding of each
    other: then (gap below ``CLOSEST_LANE_TOLERANCE``) highway-env's own search decides, so the
    answer is always highway-env's.
    """

    def __init__(self) -> None:
        super().__init__()
        self._table: dict | None = None

    def add_lane(self, _from: str, _to: str, lane) -> None:
        super().add_lane(_from, _to, lane)
        self._table = None

    def _lanes(self) -> dict:
        if self._table is None:
            indexes = [(_from, _to, _id) for _from, to_dict in self.graph.items()
                       for _to, lanes in to_dict.items() for _id in range(len(lanes))]
            lanes = [self.get_lane(index) for index in indexes]
            arcs = [k for k, lane in enumerate(lanes) if type(lane) in ARC_TYPES]
            lines = [k for k, lane in enumerate(lanes) if type(lane) in LINE_TYPES]
            a = [lanes[k] for k in arcs]
            b = [lanes[k] for k in lines]
            self._table = {
                "supported": len(arcs) + len(lines) == len(lanes) >= 2 and arcs and lines,
                "indexes": [indexes[k] for k in arcs + lines],  # arcs first, then lines
                "centre": np.array([lane.center for lane in a], dtype=float),
                "phase": np.array([lane.start_phase for lane in a]),
                "signed_radius": np.array([lane.direction * lane.radius for lane in a]),
                "radius": np.array([lane.radius for lane in a], dtype=float),
                "phase_heading": np.array([lane.start_phase + np.pi / 2 * lane.direction
                                           for lane in a]),
                "start": np.array([lane.start for lane in b], dtype=float),
                "frame": np.array([[lane.direction, lane.direction_lateral] for lane in b]),
                "line_heading": np.array([lane.heading for lane in b]),
                "length": np.array([lane.length for lane in a + b], dtype=float),
            }
        return self._table

    def get_closest_lane_index(self, position, heading=None):
        t = self._lanes()
        if not t["supported"]:
            return super().get_closest_lane_index(position, heading)
        position = np.asarray(position, dtype=float)
        # arcs: angle swept from the start phase, wrapped to [-pi, pi), and distance to centre
        d = position - t["centre"]
        swept = (np.arctan2(d[:, 1], d[:, 0]) - t["phase"] + np.pi) % (2 * np.pi) - np.pi
        s_arc = swept * t["signed_radius"]
        lat_arc = np.abs(t["radius"] - np.hypot(d[:, 0], d[:, 1]))
        # straight lanes: projections on the direction and the lateral direction
        sl = ((position - t["start"])[:, None, :] * t["frame"]).sum(axis=2)
        s = np.concatenate([s_arc, sl[:, 0]])
        distance = (np.concatenate([lat_arc, np.abs(sl[:, 1])])
                    + np.maximum(np.maximum(s - t["length"], -s), 0.0))
        if heading is not None:
            lane_heading = np.concatenate([swept + t["phase_heading"], t["line_heading"]])
            distance += np.abs((heading - lane_heading + np.pi) % (2 * np.pi) - np.pi)
        best = int(np.argmin(distance))
        nearest = distance[best]
        distance[best] = np.inf
        if distance.min() - nearest < CLOSEST_LANE_TOLERANCE * max(1.0, nearest):
            return super().get_closest_lane_index(position, heading)
        return t["indexes"][best]


def build_track(fast: bool = True) -> RoadNetwork:
    """The paper's track as a highway-env ``RoadNetwork``; with ``fast``, a ``TrackNetwork`` of
    ``StraightLane``s and ``LeanCircularLane``s (same results, less time)."""
    network = TrackNetwork() if fast else RoadNetwork()
    arc_type = LeanCircularLane if fast else CircularLane
    for _from, _to, lanes in TRACK:
        for spec in lanes:
            if spec[0] == "line":
                _, start, end, lines = spec
                lane = StraightLane(start, end, width=LANE_WIDTH, line_types=lines,
                                    speed_limit=SPEED_LIMIT)
            else:
                _, centre, radius, phase0, phase1, clockwise, lines = spec
                lane = arc_type(centre, radius, np.deg2rad(phase0), np.deg2rad(phase1),
                                    clockwise=clockwise, width=LANE_WIDTH, line_types=lines,
                                    speed_limit=SPEED_LIMIT)
            network.add_lane(_from, _to, lane)
    return network


def _check_other_vehicles(other_vehicles) -> int:
    if isinstance(other_vehicles, bool) or other_vehicles not in OTHER_VEHICLES_CHOICES:
        raise ValueError(f"other_vehicles must be one of {OTHER_VEHICLES_CHOICES} (the number "
                         f"of other cars on the track), got {other_vehicles!r}")
    return int(other_vehicles)


class LapRacetrackEnv(AbstractEnv):
    """The racetrack of "Implementation of Deep Reinforcement Learning Algorithms on Racetrack
    Environment" (see the module docstring for the track, reward and episode end).

    Args:
        other_vehicles: other cars on the track: 0, 3 or 8.
        config: highway-env configuration overrides (see ``default_config``).
        render_mode: ``None``, ``"rgb_array"`` (works headless) or ``"human"``.
        fast: use the fast occupancy grid and the vectorised closest-lane search
            (``TrackNetwork``), which give highway-env's results exactly; ``False`` runs
            highway-env's own ``OccupancyGridObservation`` and ``RoadNetwork`` (for comparisons).

    ``info`` holds ``crashed``, ``on_road``, ``on_target_segment``, ``segment`` and
    ``target_segment`` (``"a-b"`` style, ``""`` before the first step), ``offroad_steps``
    (consecutive steps off the road) and, after a step, ``rewards``: the unmapped parts
    ``lane_centering``, ``action_penalty``, ``subgoal``, ``raw`` (the reward before mapping)
    and ``reward`` (after mapping).
    """

    def __init__(self, other_vehicles: int = 0, config: dict | None = None,
                 render_mode: str | None = None, fast: bool = True) -> None:
        config = dict(config or {})
        config["other_vehicles"] = _check_other_vehicles(other_vehicles)
        self.fast = bool(fast)
        self._network: RoadNetwork | None = None
        self._current: tuple[str, str] | None = None
        self._target: tuple[str, str] | None = None
        self._offroad_steps = 0
        self._parts: dict[str, float] | None = None
        super().__init__(config, render_mode=render_mode)

    @classmethod
    def default_config(cls) -> dict:
        config = super().default_config()
        config.update({
            "observation": {
                "type": "OccupancyGrid",
                "features": ["presence", "on_road"],
                "grid_size": [[-18, 18], [-18, 18]],
                "grid_step": [2, 2],
                "as_image": False,
                "align_to_vehicle_axes": True,
            },
            "action": {
                "type": "ContinuousAction",
                "longitudinal": False,
                "lateral": True,
                "dynamical": False,
                "steering_range": [-np.pi / 4, np.pi / 4],
            },
            "simulation_frequency": 15,  # [Hz]
            "policy_frequency": 5,  # [Hz]
            "duration": 200,  # [policy steps], enforced by TimeLimit (see the registration)
            "other_vehicles": 0,
            "random_lane": False,  # the paper's runs start on lane 0
            "ego_speed": 9.0,  # [m/s]
            "ego_max_speed": 10.0,  # [m/s]
            "other_speed": 4.0,  # [m/s]
            "spawn_clearance": 15.0,  # [m] between any two cars at reset
            "collision_reward": -5.0,
            "action_reward": 0.3,
            "offroad_penalty": -1.0,
            "lane_centering_cost": 4.0,
            "subgoal_reward_ratio": 1.0,
            "reward_range": [-1.0, 2.0],  # mapped linearly to [0, 1]
            "offroad_limit": None,  # None: never end for being off road (as the paper's runs)
            "screen_width": 600,
            "screen_height": 600,
            "centering_position": [0.5, 0.5],
        })
        return config

    # --- spaces ---------------------------------------------------------------------------

    def define_spaces(self) -> None:
        super().define_spaces()
        if self.fast and self.config["observation"]["type"] == "OccupancyGrid":
            self.observation_type = FastOccupancyGridObservation(self, **self.config["observation"])
            self.observation_space = self.observation_type.space()

    # --- scene ------------------------------------------------------------------------------

    def _reset(self) -> None:
        _check_other_vehicles(self.config["other_vehicles"])
        self._current = self._target = None
        self._offroad_steps = 0
        self._parts = None
        if self._network is None:
            self._network = build_track(fast=self.fast)
        self.road = Road(network=self._network, np_random=self.np_random,
                         record_history=self.config["show_trajectories"],
                         neighbour_vehicles_connected_lanes=self.config[
                             "neighbour_vehicles_connected_lanes"])
        self._make_vehicles()

    def _make_vehicles(self) -> None:
        road, rng = self.road, self.np_random
        ego_lane = int(rng.integers(2)) if self.config["random_lane"] else 0
        lane = road.network.get_lane(("a", "b", ego_lane))
        ego = self.action_type.vehicle_class(road, lane.position(0, 0),
                                             heading=lane.heading_at(0),
                                             speed=self.config["ego_speed"])
        ego.MAX_SPEED = self.config["ego_max_speed"]
        road.vehicles.append(ego)
        self.controlled_vehicles = [ego]

        n_others = self.config["other_vehicles"]
        speed = self.config["other_speed"]
        if n_others > 0:  # the slow car at the start of the first bend
            road.vehicles.append(IDMVehicle.make_on_lane(road, ("b", "c", 0), longitudinal=0,
                                                         speed=speed))
        while len(road.vehicles) < n_others + 1:
            lane_index = road.network.random_lane_index(rng)
            length = road.network.get_lane(lane_index).length
            car = IDMVehicle.make_on_lane(road, lane_index,
                                          longitudinal=rng.uniform(0, length), speed=speed)
            if all(np.linalg.norm(car.position - v.position) >= self.config["spawn_clearance"]
                   for v in road.vehicles):
                road.vehicles.append(car)

    # --- reward and episode end -------------------------------------------------------------

    def _on_target_segment(self) -> bool:
        closest = self.road.network.get_closest_lane_index(self.vehicle.position)
        return tuple(closest[:2]) == self._current

    def _reward(self, action: np.ndarray) -> float:
        vehicle, cfg = self.vehicle, self.config
        segment = tuple(vehicle.lane_index[:2])
        if self._target is None or segment == self._target:
            self._current, self._target = segment, NEXT_SEGMENT[segment]

        longitudinal, lateral = vehicle.lane.local_coordinates(vehicle.position)
        length = vehicle.lane.length
        lane_centering = 1.0 / (1.0 + cfg["lane_centering_cost"] * lateral ** 2)
        applied = np.clip(np.asarray(action, dtype=float), -1.0, 1.0)
        action_penalty = cfg["action_reward"] * float(np.linalg.norm(applied))
        subgoal = cfg["subgoal_reward_ratio"] * (length - longitudinal) / length
        raw = lane_centering - action_penalty + subgoal

        on_road = bool(vehicle.on_road)
        on_target = self._on_target_segment()
        if not on_road or not on_target:
            raw = cfg["offroad_penalty"]
        if vehicle.crashed:
            raw = cfg["collision_reward"]
        self._offroad_steps = 0 if on_road else self._offroad_steps + 1

        reward = float(utils.lmap(raw, cfg["reward_range"], [0.0, 1.0]))
        self._parts = {"lane_centering": float(lane_centering),
                       "action_penalty": action_penalty, "subgoal": float(subgoal),
                       "raw": float(raw), "reward": reward, "on_target_segment": on_target}
        return reward

    def _is_terminated(self) -> bool:
        limit = self.config["offroad_limit"]
        return bool(self.vehicle.crashed
                    or (limit is not None and self._offroad_steps >= limit))

    def _is_truncated(self) -> bool:
        return False  # the 200-step limit is Gymnasium's TimeLimit (see the registration)

    def _info(self, obs, action=None) -> dict:
        def name(segment):
            return "" if segment is None else f"{segment[0]}-{segment[1]}"

        info = {
            "speed": float(self.vehicle.speed),
            "crashed": bool(self.vehicle.crashed),
            "on_road": bool(self.vehicle.on_road),
            "segment": name(self._current),
            "target_segment": name(self._target),
            "offroad_steps": self._offroad_steps,
            "on_target_segment": True,  # no target before the first step
        }
        if self._parts is not None:
            info["on_target_segment"] = bool(self._parts["on_target_segment"])
            info["rewards"] = {k: v for k, v in self._parts.items() if k != "on_target_segment"}
        return info
