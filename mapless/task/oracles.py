"""Ground-truth oracles: a shortest-path follower and the paper's heuristic planner.

Both read the true pose and the geodesic distance field of the environment (privileged information no learned
agent gets) and follow the ``habitat.Agent`` shape: ``reset()`` then ``act(observations) -> action``.

* ``ShortestPathFollower`` (like habitat-lab's ``ShortestPathFollower``): turn toward the next visible vertex of
  the shortest path until within half a turn of it, then move forward; STOP inside the stop radius. Without sliding
  a noisy step can pin it against a corner it aims past, so after a collision it takes one step of the planner's
  primitive choice instead.
* ``HeuristicPlanner`` (Partsey et al., section 2.2): evaluate the primitives "turn left/right N times, then move
  forward" with noiseless motion and collision filtering, pick the one whose end point has the smallest
  geodesic distance to the goal, execute only its first action and re-plan. It bounds what a perfectly
  localized agent reaches under the v2 noise (the paper: 98.6 % Success, 84.5 SPL on Gibson).
"""

from __future__ import annotations

import math

import numpy as np

from mapless.geometry import compose, to_agent_frame
from mapless.actions import MOVE_FORWARD, STOP, TURN_LEFT, TURN_RIGHT
from mapless.devices import noiseless_egomotion
from mapless.task.env import PointNavEnv


def next_waypoint(env: PointNavEnv, min_distance_m: float = 0.05) -> np.ndarray:
    """The farthest vertex of the shortest path from the agent to the goal that the agent sees in a straight
    navigable line (string pulling: the path's first vertex, then further ones around a corner while visible);
    a vertex nearer than ``min_distance_m`` (a corner node the agent stands on) gives way to the next one."""
    grid = env.scene.navgrid
    pos = env.pose[:3]
    path = grid.shortest_path(env.distance_field, pos)
    if len(path) == 0:
        return env.goal_position
    k = 0
    while k + 1 < len(path) and grid.line_of_sight(pos, path[k + 1]):
        k += 1
    if k + 1 < len(path) and math.hypot(path[k][0] - pos[0], path[k][2] - pos[2]) < min_distance_m:
        k += 1
    return path[k]


def _primitive_ends(env: PointNavEnv, pose: np.ndarray) -> list[tuple[int, np.ndarray | None]]:
    """For every primitive "k turns (k > 0 left, k < 0 right, up to half a revolution each way), then one step
    forward" from ``pose``, simulated without noise but with collision filtering: (k, pose after), None where the
    step is blocked (it moves less than half the commanded distance). Fewer turns first."""
    grid, motion = env.scene.navgrid, env.config.motion
    n_turns = int(round(360.0 / motion.turn_deg))
    forward = noiseless_egomotion(MOVE_FORWARD, motion)
    turn = math.radians(motion.turn_deg)
    out = []
    for k in sorted(range(-(n_turns // 2) + 1, n_turns // 2 + 1), key=abs):
        turned = pose.copy()
        turned[3] += k * turn
        end = grid.try_step(turned[:3], compose(turned, forward)[:3])
        moved = math.hypot(end[0] - pose[0], end[2] - pose[2])
        out.append((k, np.array([end[0], end[1], end[2], turned[3]]) if moved >= 0.5 * motion.forward_m else None))
    return out


def _first_action(k: int) -> int:
    return MOVE_FORWARD if k == 0 else TURN_LEFT if k > 0 else TURN_RIGHT


def best_primitive(env: PointNavEnv, first_action_values: dict[int, float] | None = None) -> tuple[float, int]:
    """(geodesic distance after, first action) of the primitive whose end point is nearest the goal; ties go to
    fewer turns. When no single primitive gets closer (the agent is pinned against a corner the geodesic hugs),
    pairs of primitives are searched, and the first action of the best pair is returned. ``first_action_values``,
    when given, is filled with each motion action's best single-primitive distance (inf: every primitive starting
    with it is blocked), or left empty when the pair search decided."""
    grid, field = env.scene.navgrid, env.distance_field
    here = env.distance_to_goal()
    ends = _primitive_ends(env, env.pose)
    best = (math.inf, 0)
    values = {MOVE_FORWARD: math.inf, TURN_LEFT: math.inf, TURN_RIGHT: math.inf}
    for k, end in ends:
        if end is not None:
            value = grid.distance_at(field, end[:3])
            values[_first_action(k)] = min(values[_first_action(k)], value)
            if value < best[0] - 1e-9:
                best = (value, k)
    if best[0] < here - 1e-3:
        if first_action_values is not None:
            first_action_values.update(values)
        return best[0], _first_action(best[1])
    for k, end in ends:
        if end is None:
            continue
        for _, end2 in _primitive_ends(env, end):
            if end2 is not None:
                value = grid.distance_at(field, end2[:3])
                if value < best[0] - 1e-9:
                    best = (value, k)
    return best[0], _first_action(best[1])


def acceptable_actions(action: int, first_action_values: dict[int, float], margin_m: float) -> int:
    """The set of actions a set-valued teacher accepts, as a bitmask over action ids (bit ``a`` set: ``a`` is in
    it): the oracle's own ``action``, plus every motion action whose best single primitive ends within ``margin_m``
    of the best one's geodesic distance (turning costs no path length, so these are as good for SPL up to the
    margin). STOP, or values left empty (the pair search decided), accept the oracle's action alone."""
    mask = 1 << action
    if action == STOP or not first_action_values:
        return mask
    best = min(first_action_values.values())
    for a, value in first_action_values.items():
        if value <= best + margin_m:
            mask |= 1 << a
    return mask


class ShortestPathFollower:
    """Greedy follower of the geodesic path on ground-truth pose."""

    def __init__(self, env: PointNavEnv, stop_radius_m: float = 0.25) -> None:
        self.env = env
        self.stop_radius_m = stop_radius_m

    def reset(self) -> None:
        """Nothing to reset: the follower is memoryless."""

    def act(self, observations: dict | None = None) -> int:
        env = self.env
        if env.distance_to_goal() < self.stop_radius_m:
            return STOP
        if env.collided:
            return best_primitive(env)[1]
        xz = to_agent_frame(env.pose, next_waypoint(env))
        angle = math.atan2(-xz[0], -xz[1])
        half_turn = math.radians(env.config.motion.turn_deg) / 2
        if abs(angle) > half_turn:
            return TURN_LEFT if angle > 0 else TURN_RIGHT
        return MOVE_FORWARD

    def acceptable(self, action: int, margin_m: float) -> int:
        """``acceptable_actions`` of ``action`` (this follower's last one) at the env's current state."""
        values: dict[int, float] = {}
        if action != STOP:
            best_primitive(self.env, values)
        return acceptable_actions(action, values, margin_m)


class HeuristicPlanner:
    """The paper's oracle planner: best "turn x N, then forward" primitive by geodesic distance, first action only."""

    def __init__(self, env: PointNavEnv, stop_radius_m: float = 0.2, min_gain_m: float = 0.02) -> None:
        self.env = env
        self.stop_radius_m = stop_radius_m
        self.min_gain_m = min_gain_m
        self.first_action_values: dict[int, float] = {}
        """Each motion action's best single-primitive distance at the last ``act`` (empty at STOP)."""

    def reset(self) -> None:
        """Nothing to reset: the planner re-plans from the true pose every step."""

    def act(self, observations: dict | None = None) -> int:
        env = self.env
        self.first_action_values = {}
        d = env.distance_to_goal()
        if d < self.stop_radius_m:
            return STOP
        value, action = best_primitive(env, self.first_action_values)
        if d < env.config.task.success_distance_m and value > d - self.min_gain_m:
            return STOP
        return action

    def acceptable(self, action: int, margin_m: float) -> int:
        """``acceptable_actions`` of ``action`` (this planner's last one), from the values its ``act`` computed."""
        return acceptable_actions(action, self.first_action_values, margin_m)
