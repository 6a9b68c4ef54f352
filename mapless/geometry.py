"""Frames, poses, egomotion and the point goal: the conventions of mapless, written once.

World frame (Habitat's): right-handed, **y up**; the floor is the x-z plane. An agent at yaw 0 looks along **-z**
and has its right along +x. Yaw is the rotation about +y in radians; positive yaw turns the agent to its **left**
(counter-clockwise seen from above), so TURN_LEFT adds +turn and TURN_RIGHT adds -turn.

Agent frame: the world axes rotated by the agent's yaw: x = right, y = up, z = backward (forward is -z).

Pose: float64 array ``(x, y, z, yaw)``: position of the agent's floor point in metres (world frame) and yaw.

Egomotion of a step: the pose after the step expressed in the agent frame before it, ``(dx, dy, dz, dyaw)``
(the official VO code's target order [tx, ty, tz, yaw]). A noiseless MOVE_FORWARD is (0, 0, -0.25, 0); a
noiseless TURN_LEFT is (0, 0, 0, +pi/6). ``compose(pose, egomotion)`` gives the pose after the step;
``relative(before, after)`` recovers the egomotion; ``inverse`` inverts either.

Rotation quaternions are ``(x, y, z, w)`` as in Habitat's episode files; a yaw-only rotation is
``(0, sin(yaw/2), 0, cos(yaw/2))``.

Point goal: ``(rho, theta)`` = distance and angle of the goal from the agent in the floor plane, theta positive
to the agent's **left**; Habitat's ``pointgoal`` sensor is ``[rho, -phi]`` with ``phi = atan2(v_x, -v_z)`` for
the goal vector v in the agent frame, which is this theta.

Camera: mounted ``mount_height_m`` above the floor point, pitched by ``pitch_deg`` about its x axis (negative looks
down), looking along its -z; pixel (row, col) has row 0 at the image top. Intrinsics are a pinhole with square
pixels whose horizontal field of view is HFOV: fx = fy = (W / 2) / tan(hfov / 2), principal point (W / 2, H / 2).
Depth is z-depth along the optical axis (not range).
"""

from __future__ import annotations

import math

import numpy as np

TWO_PI = 2.0 * math.pi


def wrap_angle(angle):
    """Map angles (radians, float or ndarray) to [-pi, pi)."""
    if isinstance(angle, np.ndarray):
        return (angle + math.pi) % TWO_PI - math.pi
    return (float(angle) + math.pi) % TWO_PI - math.pi


def yaw_rotation(yaw: float) -> np.ndarray:
    """3x3 rotation about +y by ``yaw`` radians (agent frame -> world frame)."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def pitch_rotation(pitch: float) -> np.ndarray:
    """3x3 rotation about +x by ``pitch`` radians (negative: the camera looks down)."""
    c, s = math.cos(pitch), math.sin(pitch)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def forward_vector(yaw: float) -> np.ndarray:
    """World direction the agent faces at ``yaw``: (-sin yaw, 0, -cos yaw)."""
    return np.array([-math.sin(yaw), 0.0, -math.cos(yaw)])


def right_vector(yaw: float) -> np.ndarray:
    """World direction to the agent's right at ``yaw``: (cos yaw, 0, -sin yaw)."""
    return np.array([math.cos(yaw), 0.0, -math.sin(yaw)])


def make_pose(position: np.ndarray | list[float], yaw: float) -> np.ndarray:
    """Pose array (x, y, z, yaw) from a position and a yaw."""
    x, y, z = (float(v) for v in position)
    return np.array([x, y, z, float(wrap_angle(float(yaw)))], dtype=np.float64)


def compose(pose: np.ndarray, motion: np.ndarray) -> np.ndarray:
    """Apply ``motion`` (expressed in ``pose``'s agent frame) to ``pose``; both (..., 4) float64."""
    pose = np.asarray(pose, dtype=np.float64)
    motion = np.asarray(motion, dtype=np.float64)
    if pose.shape == (4,) and motion.shape == (4,):  # scalar fast path (every env step)
        x, y, z, yaw = pose.tolist()
        dx, dy, dz, dyaw = motion.tolist()
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([x + c * dx + s * dz, y + dy, z - s * dx + c * dz, wrap_angle(yaw + dyaw)])
    c, s = np.cos(pose[..., 3]), np.sin(pose[..., 3])
    dx, dy, dz = motion[..., 0], motion[..., 1], motion[..., 2]
    out = np.empty(np.broadcast_shapes(pose.shape, motion.shape))
    out[..., 0] = pose[..., 0] + c * dx + s * dz
    out[..., 1] = pose[..., 1] + dy
    out[..., 2] = pose[..., 2] - s * dx + c * dz
    out[..., 3] = wrap_angle(pose[..., 3] + motion[..., 3])
    return out


def inverse(pose: np.ndarray) -> np.ndarray:
    """The inverse rigid motion: ``compose(p, inverse(p))`` is the identity (0, 0, 0, 0)."""
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape == (4,):
        x, y, z, yaw = pose.tolist()
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([-(c * x - s * z), -y, -(s * x + c * z), wrap_angle(-yaw)])
    c, s = np.cos(pose[..., 3]), np.sin(pose[..., 3])
    x, y, z = pose[..., 0], pose[..., 1], pose[..., 2]
    out = np.empty(pose.shape)
    out[..., 0] = -(c * x - s * z)
    out[..., 1] = -y
    out[..., 2] = -(s * x + c * z)
    out[..., 3] = wrap_angle(-pose[..., 3])
    return out


def relative(before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """Egomotion taking ``before`` to ``after``, in ``before``'s agent frame: compose(before, rel) == after."""
    return compose(inverse(before), after)


def yaw_to_quaternion(yaw: float) -> np.ndarray:
    """Yaw-only rotation as a quaternion (x, y, z, w)."""
    return np.array([0.0, math.sin(yaw / 2.0), 0.0, math.cos(yaw / 2.0)])


def quaternion_to_yaw(quat: np.ndarray | list[float]) -> float:
    """Heading of a rotation quaternion (x, y, z, w): the yaw of the rotated -z axis projected on the floor."""
    x, y, z, w = (float(v) for v in quat)
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if norm < 1e-9:
        raise ValueError("zero quaternion")
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    # Third column of the rotation matrix (the image of +z); forward is its negation.
    fx = -(2.0 * (x * z + w * y))
    fz = -(1.0 - 2.0 * (x * x + y * y))
    return math.atan2(-fx, -fz)


def polar_goal(pose: np.ndarray, goal_position: np.ndarray) -> np.ndarray:
    """Point goal (rho, theta) of a world goal position seen from ``pose``; theta positive to the left."""
    v = to_agent_frame(pose, goal_position)
    return cartesian_to_polar(v)


def to_agent_frame(pose: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Floor-plane coordinates (x right, z backward) of a world point in the agent frame of ``pose``."""
    dx = float(point[0]) - float(pose[0])
    dz = float(point[2]) - float(pose[2])
    c, s = math.cos(pose[3]), math.sin(pose[3])
    return np.array([c * dx - s * dz, s * dx + c * dz])


def cartesian_to_polar(xz: np.ndarray) -> np.ndarray:
    """Agent-frame floor vector (x right, z backward) -> (rho, theta), theta positive to the left."""
    x, z = float(xz[0]), float(xz[1])
    return np.array([math.hypot(x, z), math.atan2(-x, -z)])


def polar_to_cartesian(goal: np.ndarray) -> np.ndarray:
    """(rho, theta) -> agent-frame floor vector (x right, z backward); inverse of ``cartesian_to_polar``."""
    rho, theta = float(goal[0]), float(goal[1])
    return np.array([-rho * math.sin(theta), -rho * math.cos(theta)])


def move_goal(goal_xz: np.ndarray, motion: np.ndarray) -> np.ndarray:
    """Re-express an agent-frame floor point after the agent moved by egomotion ``motion``."""
    c, s = math.cos(motion[3]), math.sin(motion[3])
    dx = float(goal_xz[0]) - float(motion[0])
    dz = float(goal_xz[1]) - float(motion[2])
    return np.array([c * dx - s * dz, s * dx + c * dz])


def camera_intrinsics(width: int, height: int, hfov_deg: float) -> tuple[float, float, float, float]:
    """(fx, fy, cx, cy) in pixels of the square-pixel pinhole with horizontal FOV ``hfov_deg``."""
    fx = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    return fx, fx, width / 2.0, height / 2.0


def camera_to_world(pose: np.ndarray, mount_height_m: float, pitch_deg: float) -> np.ndarray:
    """4x4 world-from-camera transform of the camera mounted on an agent at ``pose``."""
    m = np.eye(4)
    m[:3, :3] = yaw_rotation(float(pose[3])) @ pitch_rotation(math.radians(pitch_deg))
    m[:3, 3] = [pose[0], pose[1] + mount_height_m, pose[2]]
    return m


def pixel_rays(width: int, height: int, hfov_deg: float) -> np.ndarray:
    """(H, W, 3) camera-frame directions through pixel centres, scaled so the z component is -1 (z-depth 1)."""
    fx, fy, cx, cy = camera_intrinsics(width, height, hfov_deg)
    cols = (np.arange(width) + 0.5 - cx) / fx
    rows = (np.arange(height) + 0.5 - cy) / fy
    u, v = np.meshgrid(cols, rows)
    return np.stack([u, -v, -np.ones_like(u)], axis=-1)
