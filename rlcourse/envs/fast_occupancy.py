"""A faster drop-in for highway-env's ``OccupancyGridObservation``, with identical output.

Written for the course's version of the racetrack of the paper "Implementation of Deep
Reinforcement Learning Algorithms on Racetrack Environment" (``rlcourse/LapRacetrack-v0``), where
highway-env 1.12.2's occupancy grid takes about 88% of a step.

What highway-env computes
-------------------------
For features ``presence`` and ``on_road`` (the paper's), with ``align_to_vehicle_axes``:

* **presence**: for every vehicle on the road (the observer included), its position relative to
  the observer, ``d = p - p_ego``, is rotated into the observer's frame,
  ``(u, v) = R(-psi) d = (c dx + s dy, -s dx + c dy)`` with ``c, s = cos psi, sin psi``, and the
  cell ``(floor((u - x_min) / step_x), floor((v - y_min) / step_y))`` is set to 1 if inside the
  grid.
  highway-env builds a pandas DataFrame of every vehicle's ``to_dict`` for this, which is slow.
* **on_road** (``fill_road_layer_by_lanes``): *not* a raster of the road surface. For every lane
  of the network, with ``s0`` the observer's longitudinal coordinate on that lane, waypoints
  ``w = arange(s0 - 100, s0 + 100, min(grid_step)).clip(0, length)`` are placed on the lane's
  centre line, and each waypoint's cell (as above) is set to 1. The waypoints move with the
  observer (their offset is ``s0`` modulo the spacing), so a raster precomputed once cannot
  reproduce the layer exactly; this module vectorises the computation instead.

How identity is kept
--------------------
* ``s0`` comes from each lane's own ``local_coordinates`` and the waypoints from the same
  ``np.arange(...).clip(...)`` call, so the waypoints are bit-for-bit highway-env's.
* Waypoint positions (``start + w * direction`` on straight lanes,
  ``center + radius * (cos phi, sin phi)``, ``phi = direction * w / radius + start_phase``, on arcs)
  and the rotation are evaluated with NumPy over all waypoints at once, in the same order of
  operations. Whole-array ``cos``/``sin`` and the rotation done as ``c * x + s * y`` (highway-env
  uses a 2 x 2 matrix product, which BLAS may fuse) can differ from highway-env's scalar results
  in the last bit, which only matters for a point within rounding of a cell boundary. Every point
  whose scaled coordinate is within ``BOUNDARY_TOLERANCE`` of an integer is therefore recomputed
  with highway-env's own ``lane.position`` and ``pos_to_index``; a last-bit difference cannot move
  any other point to another cell.
* The presence layer calls highway-env's own ``pos_to_index`` on the same relative coordinates
  that ``Vehicle.to_dict`` produces (``p[0] - p_ego[0]``, ``p[1] - p_ego[1]``), without pandas.

Any configuration this class does not handle (other features, ``absolute``, ``as_image``, lane
types other than straight and circular) falls back to highway-env's implementation.
"""

from __future__ import annotations

import numpy as np
from highway_env.envs.common.observation import OccupancyGridObservation
from highway_env.road.lane import CircularLane, StraightLane

BOUNDARY_TOLERANCE = 1e-7
"""Scaled cell coordinates this close to an integer are recomputed exactly as highway-env does."""

LANE_PERCEPTION_DISTANCE = 100.0
"""highway-env's default ``lane_perception_distance`` of ``fill_road_layer_by_lanes`` [m]."""


class LeanCircularLane(CircularLane):
    """highway-env's ``CircularLane`` with the same ``local_coordinates``, minus the overhead.

    The same NumPy operations in the same order (``np.linalg.norm`` of a vector is
    ``np.sqrt(v.dot(v))``), so the results are bit-for-bit highway-env's; about twice as fast,
    which matters because the other cars' IDM/MOBIL models call it hundreds of times a step.
    """

    def local_coordinates(self, position: np.ndarray) -> tuple[float, float]:
        delta = position - self.center
        phi = np.arctan2(delta[1], delta[0])
        phi = self.start_phase + ((phi - self.start_phase + np.pi) % (2 * np.pi) - np.pi)
        r = np.sqrt(delta.dot(delta))
        return (self.direction * (phi - self.start_phase) * self.radius,
                self.direction * (self.radius - r))


ARC_TYPES = (CircularLane, LeanCircularLane)
LINE_TYPES = (StraightLane,)


class _LaneTable:
    """The lanes of one road network as flat arrays, built once per network."""

    def __init__(self, network) -> None:
        self.network = network  # kept so that the id used as cache key stays valid
        self.lanes = [lane for _from in network.graph for _to in network.graph[_from]
                      for lane in network.graph[_from][_to]]
        self.supported = all(type(lane) in ARC_TYPES + LINE_TYPES for lane in self.lanes)
        n = len(self.lanes)
        self.is_arc = np.array([type(lane) in ARC_TYPES for lane in self.lanes], dtype=bool)
        self.origin = np.zeros((n, 2))      # straight: start; arc: centre
        self.axis = np.zeros((n, 2))        # straight: unit direction
        self.sign = np.zeros(n)             # arc: +1 clockwise, -1 counter-clockwise
        self.radius = np.ones(n)
        self.phase = np.zeros(n)
        for k, lane in enumerate(self.lanes):
            if self.is_arc[k]:
                self.origin[k] = lane.center
                self.sign[k] = lane.direction
                self.radius[k] = lane.radius
                self.phase[k] = lane.start_phase
            elif self.supported:
                self.origin[k] = lane.start
                self.axis[k] = lane.direction


class FastOccupancyGridObservation(OccupancyGridObservation):
    """highway-env's ``OccupancyGridObservation``, vectorised; same arguments, same output.

    Handles ``features`` drawn from ``presence`` and ``on_road`` with relative coordinates and
    float output (``as_image=False``), aligned to the vehicle's axes or not; anything else is
    passed to highway-env's own ``observe``.
    """

    SUPPORTED_FEATURES = frozenset({"presence", "on_road"})

    def __init__(self, env, **kwargs) -> None:
        super().__init__(env, **kwargs)
        self._tables: dict[int, _LaneTable] = {}
        self._fast = (set(self.features) <= self.SUPPORTED_FEATURES and not self.absolute
                      and not self.as_image)

    def _table(self, network) -> _LaneTable:
        table = self._tables.get(id(network))
        if table is None or table.network is not network:
            if len(self._tables) > 8:  # a new network every reset: do not keep them all
                self._tables.clear()
            table = self._tables[id(network)] = _LaneTable(network)
        return table

    def observe(self) -> np.ndarray:
        road = self.env.road
        if not self._fast or not road:
            return super().observe()
        table = self._table(road.network)
        if not table.supported:
            return super().observe()
        grid = np.zeros(self.grid.shape)
        for layer, feature in enumerate(self.features):
            if feature == "presence":
                self._fill_presence(grid[layer], road)
            else:
                self._fill_on_road(grid[layer], table)
        # highway-env clips to [-1, 1] and turns the unset (NaN) cells into 0: here all cells are
        # already 0 or 1.
        return grid.astype(self.space().dtype)

    def _in_grid(self, cell) -> bool:
        return 0 <= cell[0] < self.grid.shape[-2] and 0 <= cell[1] < self.grid.shape[-1]

    def _fill_presence(self, layer: np.ndarray, road) -> None:
        ego = self.observer_vehicle.position
        for vehicle in road.vehicles:
            # exactly Vehicle.to_dict(observer)'s "x" and "y"
            relative = (vehicle.position[0] - ego[0], vehicle.position[1] - ego[1])
            cell = self.pos_to_index(relative, relative=True)
            if self._in_grid(cell):
                layer[cell] = 1.0

    def _fill_on_road(self, layer: np.ndarray, table: _LaneTable) -> None:
        observer = self.observer_vehicle
        ego = observer.position
        spacing = np.amin(self.grid_step)
        distance = LANE_PERCEPTION_DISTANCE
        waypoints, owners = [], []
        for k, lane in enumerate(table.lanes):
            origin, _ = lane.local_coordinates(ego)
            w = np.arange(origin - distance, origin + distance, spacing).clip(0, lane.length)
            waypoints.append(w)
            owners.append(np.full(w.shape, k))
        w = np.concatenate(waypoints)
        lane_of = np.concatenate(owners)

        # Waypoint positions, in the same order of operations as lane.position(w, 0).
        arc = table.is_arc[lane_of]
        phi = table.sign[lane_of] * w / table.radius[lane_of] + table.phase[lane_of]
        radius = table.radius[lane_of]
        arc_offset = np.stack([radius * np.cos(phi), radius * np.sin(phi)], axis=1)
        line_offset = w[:, None] * table.axis[lane_of]
        points = table.origin[lane_of] + np.where(arc[:, None], arc_offset, line_offset)

        # Cell coordinates, as pos_to_index does them.
        dx, dy = points[:, 0] - ego[0], points[:, 1] - ego[1]
        if self.align_to_vehicle_axes:
            c, s = np.cos(observer.heading), np.sin(observer.heading)
            dx, dy = c * dx + s * dy, -s * dx + c * dy
        fx = (dx - self.grid_size[0, 0]) / self.grid_step[0]
        fy = (dy - self.grid_size[1, 0]) / self.grid_step[1]
        ix, iy = np.floor(fx), np.floor(fy)

        # Points within rounding of a cell boundary: recompute exactly as highway-env does.
        near = ((np.abs(fx - np.round(fx)) < BOUNDARY_TOLERANCE)
                | (np.abs(fy - np.round(fy)) < BOUNDARY_TOLERANCE))
        for p in np.flatnonzero(near):
            lane = table.lanes[lane_of[p]]
            ix[p], iy[p] = self.pos_to_index(lane.position(w[p], 0))

        nx, ny = self.grid.shape[-2], self.grid.shape[-1]
        inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        layer[ix[inside].astype(np.intp), iy[inside].astype(np.intp)] = 1.0


def reference_observation(env, config: dict | None = None) -> np.ndarray:
    """highway-env's own ``OccupancyGridObservation`` of ``env``'s current state (for tests)."""
    config = dict(env.unwrapped.config["observation"] if config is None else config)
    config.pop("type", None)
    return OccupancyGridObservation(env.unwrapped, **config).observe()
