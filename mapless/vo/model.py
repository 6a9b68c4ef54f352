"""The visual odometry network: a frame pair and the action taken between them -> the step's egomotion.

Model (PAPER.md section 2.3, DESIGN.md "Visual odometry"): the pair is stacked on channels (``stack_pair``), a
half-width ResNet with GroupNorm encodes it to a (C, h, w) map (``mapless.nets.resnet``), a 3x3 conv + GroupNorm(1)
+ ReLU compresses it to ``compression_channels`` and it is flattened; a head of ``fc_layers`` Linear layers (hidden
ones ``fc_width`` wide with ReLU, dropout between layers) gives the egomotion. The action enters as a frozen random
vector of length ``embedding_dim`` (a buffer drawn once from N(0, 1) with ``VOModelConfig.seed``), concatenated
after the features to the first FC input ('fc1') or to every FC input ('fc2'). Dropout acts on the features only,
before the embedding is concatenated: the paper found dropout on the embedding hurt.

Differences from the official code (rpartsey/pointgoal-navigation ``VONetV3``), all config or documentation: its
channel order is [depth_t, rgb_t, depth_t1, rgb_t1]; its embedding is an ``nn.Embedding`` over the 4 env actions
(used detached) and is concatenated *before* the features; its dropout also acts on the flattened features before
the first FC; its paper configs use hidden sizes [512, 512], i.e. ``fc_layers=3``, and 35 compression channels.

De-rotation (``VOModelConfig.derotate``, beyond the paper): before the encoder, frame t+1 of a turn pair is warped
into frame t's view by the turn's commanded yaw (``derotation_grids``: the camera's pure rotation, a homography
that needs no depth), so what is left for the network is the actuation noise, as in a forward pair. It runs inside
``forward``, so training, test-time ensembling and the agent see the same input; forward rows are not touched.
Refinement (``VOModelConfig.refine``, beyond the paper): a frozen first pass (``VOModel.base``, the same network
without ``refine``) estimates the step; frame t is re-projected into the view of the camera at that estimate
through frame t+1's depth (``VOModel.warp``), and the network itself
estimates the motion left between the aligned frames (a residual of ~1 px instead of a 30 deg turn or a 25 cm step),
composed onto the first estimate (``compose_egomotion``).

Output: (B, 4) float32 ``(dx, dy, dz, dyaw)``, the pose after the step in the agent frame before it (metres,
radians), the convention of ``mapless/geometry.py`` (x right, y up, z backward, yaw left-positive).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from mapless.actions import MOVE_FORWARD, TURN_RIGHT
from mapless.checkpoint import CheckpointError, CheckpointKind, checkpoint_config, load_weights, read_checkpoint
from mapless.config import CameraConfig, Config, MotionConfig, VOModelConfig
from mapless.geometry import pitch_rotation, pixel_rays, yaw_rotation
from mapless.vo.error_model import CONSERVATIVE_ERROR_MODEL, stored_error_model
from mapless.nets.resnet import NormLayer, ResNet, build_resnet, compression_head, feature_size

EGOMOTION_DIM = 4
"""Outputs of the model: (dx, dy, dz, dyaw)."""

CHECKPOINT_FORMAT = "mapless.vo.checkpoint/1"
"""The ``format`` entry of every VO checkpoint."""

CHECKPOINT_KEYS = ("model", "optimizer", "config", "epoch", "batches_done", "step", "best_val_loss", "rng")
"""Entries every VO checkpoint has (a shipped one keeps them, with the optimizer and RNG states emptied)."""

_FRAME_CHANNELS = {"rgbd": ("rgb", "depth"), "depth": ("depth",), "rgb": ("rgb",)}


def _sensors(modalities: str) -> tuple[str, ...]:
    if modalities not in _FRAME_CHANNELS:
        raise ValueError(f"unknown VO modalities {modalities!r}; expected one of {', '.join(_FRAME_CHANNELS)}")
    return _FRAME_CHANNELS[modalities]


def pair_channels(modalities: str) -> tuple[str, ...]:
    """Names of the stacked channels in order, e.g. rgbd: ('rgb_t.r', ..., 'depth_t', 'rgb_t1.r', ..., 'depth_t1').

    Frame t fills the first half of the channels and frame t+1 the second, so swapping the frames (the Swap
    augmentation) swaps the two halves.
    """
    names = []
    for frame in ("t", "t1"):
        for sensor in _sensors(modalities):
            names += [f"rgb_{frame}.{c}" for c in "rgb"] if sensor == "rgb" else [f"depth_{frame}"]
    return tuple(names)


def _sensor_tensor(obs: Mapping[str, np.ndarray | torch.Tensor], sensor: str, modalities: str) -> torch.Tensor:
    """One batched sensor of a frame as given, (B, H, W, C) (numpy arrays become tensors without a copy)."""
    if sensor not in obs:
        raise ValueError(f"VO modalities {modalities!r} need observation {sensor!r}; got {sorted(obs)}")
    x = torch.as_tensor(obs[sensor])
    want = 3 if sensor == "rgb" else 1
    if x.ndim != 4 or x.shape[-1] != want:
        raise ValueError(f"observation {sensor!r} must be (B, H, W, {want}), got {tuple(x.shape)}")
    return x


def stack_pair(
    obs_t: Mapping[str, np.ndarray | torch.Tensor],
    obs_t1: Mapping[str, np.ndarray | torch.Tensor],
    modalities: str,
    size: tuple[int, int] | None = None,
) -> torch.Tensor:
    """The VO input of batched frames t and t+1: (B, C, H, W) float32, channels in ``pair_channels`` order.

    ``obs_t``, ``obs_t1``: dicts with ``rgb`` (B, H, W, 3) uint8 and/or ``depth`` (B, H, W, 1) float32 in [0, 1]
    (numpy or torch). rgbd gives [rgb_t (3), depth_t (1), rgb_t1 (3), depth_t1 (1)] = 8 channels, rgb scaled to
    [0, 1] (divided by 255) and depth kept as observed (normalized, 0 = invalid); 'depth' gives [depth_t,
    depth_t1], 'rgb' [rgb_t, rgb_t1]. ``size = (height, width)`` resizes every channel alike: area averaging when
    neither side grows (e.g. 360x640 -> 180x320 averages 2x2 blocks, invalid zeros included), bilinear otherwise;
    None or the frames' own size leaves them as they are.

    Each sensor is converted once, straight into its channels of one preallocated tensor (no intermediate frame
    tensors or concatenations: this runs in every DataLoader worker for every batch).
    """
    frames = [[_sensor_tensor(obs, sensor, modalities) for sensor in _sensors(modalities)] for obs in (obs_t, obs_t1)]
    shapes = [[tuple(x.shape[:3]) for x in frame] for frame in frames]
    if len({shape for frame in shapes for shape in frame}) != 1:
        raise ValueError(f"frames t and t+1 differ in shape: {shapes[0]} vs {shapes[1]}")
    batch, height, width = shapes[0][0]
    channels = sum(x.shape[-1] for frame in frames for x in frame)
    pair = torch.empty((batch, channels, height, width), dtype=torch.float32)
    c = 0
    for frame in frames:
        for sensor, x in zip(_sensors(modalities), frame):
            block = pair[:, c : c + x.shape[-1]]
            block.copy_(x.permute(0, 3, 1, 2))
            if sensor == "rgb":
                block.div_(255.0)
            c += x.shape[-1]
    if size is not None and tuple(size) != (height, width):
        out_height, out_width = size
        if out_height <= height and out_width <= width:
            pair = F.interpolate(pair, size=(out_height, out_width), mode="area")
        else:
            pair = F.interpolate(pair, size=(out_height, out_width), mode="bilinear", align_corners=False)
    return pair.contiguous()


def vo_action(env_action: np.ndarray | torch.Tensor | int) -> torch.Tensor:
    """Embedding index of env actions: MOVE_FORWARD 1, TURN_LEFT 2, TURN_RIGHT 3 -> 0, 1, 2 (int64).

    STOP (0) has no egomotion to estimate and raises ValueError, as does anything outside 1..3.
    """
    action = torch.as_tensor(env_action, dtype=torch.int64)
    if action.numel() and (action.min() < MOVE_FORWARD or action.max() > TURN_RIGHT):
        raise ValueError(f"VO actions must be MOVE_FORWARD, TURN_LEFT or TURN_RIGHT (1..3), got {action.tolist()}")
    return action - MOVE_FORWARD


def _sample_positions(x, y, ahead, hfov_deg: float, height: int, width: int) -> tuple:
    """Normalized ``grid_sample`` (x, y) positions (``align_corners=False``) of camera-frame points with components
    ``x``, ``y`` and distance ``ahead`` = -z along the optical axis (numpy arrays or tensors alike)."""
    tan_x = math.tan(math.radians(hfov_deg) / 2.0)
    tan_y = tan_x * height / width
    return x / ahead / tan_x, -y / ahead / tan_y


def derotation_grids(
    height: int, width: int, hfov_deg: float, pitch_deg: float, turn_deg: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """``grid_sample`` grids and depth factors that warp frame t+1 of a commanded turn into frame t's view.

    Returns ``grid`` (2, height, width, 2) float32, normalized (x, y) sampling positions in frame t+1 for every
    pixel centre of frame t (``align_corners=False`` convention; rays that leave frame t+1's view sample outside
    [-1, 1], i.e. zeros), and ``depth_scale`` (2, height, width) float32, the factor from frame t+1's z-depth of
    the sampled point to its z-depth in frame t; row 0 is TURN_LEFT (agent yaw +``turn_deg``), row 1 TURN_RIGHT.

    Geometry (``mapless.geometry``: x right, y up, z backward; the camera pitched by ``pitch_deg`` about x, at the
    agent's vertical axis): a turn by yaw ``a`` rotates the camera by ``R = P^T Y(a)^T P`` (P the pitch, Y the yaw
    rotation), so frame t's ray ``d`` (z = -1) meets frame t+1 along ``q = R d``, seen at pixel ``q_x / -q_z``,
    ``q_y / q_z`` (times the focal length) with z-depth ``s * -q_z`` for a point at z-depth ``s`` in frame t. For
    a pure rotation the warp is exact (up to bilinear resampling); a turn's actuation noise is what remains.
    """
    rays = pixel_rays(width, height, hfov_deg).reshape(-1, 3)
    pitch = pitch_rotation(math.radians(pitch_deg))
    grids, scales = [], []
    for yaw in (math.radians(turn_deg), -math.radians(turn_deg)):
        q = rays @ (pitch.T @ yaw_rotation(yaw).T @ pitch).T
        ahead = -q[:, 2]
        visible = ahead > 1e-6
        depth = np.where(visible, ahead, 1.0)
        grid = np.stack(_sample_positions(q[:, 0], q[:, 1], depth, hfov_deg, height, width), axis=-1)
        grid[~visible] = 2.0  # outside [-1, 1]: zeros
        grids.append(grid.reshape(height, width, 2))
        scales.append(np.where(visible, 1.0 / depth, 0.0).reshape(height, width))
    return (torch.from_numpy(np.stack(grids)).float(), torch.from_numpy(np.stack(scales)).float())


def camera_motion(egomotion: torch.Tensor, pitch_deg: float) -> tuple[torch.Tensor, torch.Tensor]:
    """``(rotation (B, 3, 3), offset (B, 3))`` taking camera coordinates after a step ``egomotion`` (B, 4) to those
    before it: a point at ``Y`` in the later camera is at ``rotation @ Y + offset`` in the earlier one.

    The camera, pitched by ``pitch_deg`` about x (P), sits on the agent's vertical axis, so the agent's yaw Y(dyaw)
    and translation t = (dx, dy, dz) move it by ``rotation = P^T Y P`` and ``offset = P^T t`` (the camera height
    cancels: a yaw keeps the vertical axis)."""
    yaw = egomotion[:, 3]
    c, s = torch.cos(yaw), torch.sin(yaw)
    zero, one = torch.zeros_like(c), torch.ones_like(c)
    turn = torch.stack([c, zero, s, zero, one, zero, -s, zero, c], dim=1).view(-1, 3, 3)
    pitch = torch.as_tensor(pitch_rotation(math.radians(pitch_deg)), dtype=egomotion.dtype, device=egomotion.device)
    return pitch.T @ turn @ pitch, egomotion[:, :3] @ pitch


def compose_egomotion(first: torch.Tensor, then: torch.Tensor) -> torch.Tensor:
    """(B, 4) egomotion of ``first`` followed by ``then`` (expressed in the agent frame after ``first``): the torch
    form of ``mapless.geometry.compose`` for relative motions (the yaw is not wrapped)."""
    c, s = torch.cos(first[:, 3]), torch.sin(first[:, 3])
    return torch.stack([first[:, 0] + c * then[:, 0] + s * then[:, 2], first[:, 1] + then[:, 1],
                        first[:, 2] - s * then[:, 0] + c * then[:, 2], first[:, 3] + then[:, 3]], dim=1)


def build_encoder(config: VOModelConfig, norm_layer: NormLayer | None = None) -> ResNet:
    """The ResNet named by ``config.encoder`` for ``config.in_channels`` input channels."""
    return build_resnet(config.encoder, config.in_channels, config.base_planes, norm_layer)


class VOModel(nn.Module):
    """Egomotion of a step from the stacked frame pair and the action index.

    ``forward(pair, action)``: pair (B, config.in_channels, input_height, input_width) float32 from
    ``stack_pair``; action (B,) int64 in [0, num_actions) from ``vo_action`` (ignored and optional when
    ``embedding == 'none'``). Returns (B, 4) float32 (dx, dy, dz, dyaw), metres and radians.

    ``norm_layer`` replaces the encoder's GroupNorm (e.g. ``nn.BatchNorm2d``); the compression norm stays
    GroupNorm(1) as in the paper. ``action_embedding`` is a (num_actions, embedding_dim) float32 buffer: saved in the
    state dict, never trained.

    ``config.derotate`` and ``config.refine`` need the ``camera`` the frames come
    from (its FOV, pitch and depth encoding) and the ``motion`` whose ``turn_deg`` and ``forward_m`` the steps
    were commanded with; ``VOModel.from_config(config)`` passes a full Config's. The warps' constants are
    non-persistent buffers, so state dicts are the same with and without them.

    With ``config.refine`` the model holds its first pass as ``base`` (a ``VOModel`` of the same config without
    ``refine``; its weights are the state dict's ``base.*`` entries, frozen: no gradients, always in eval mode) and
    the derotation applies to that pass only. In training mode the first estimate gets Gaussian noise
    (``config.refine_noise_m`` / ``refine_noise_rad``, from torch's global generator) before the warp.
    """

    def __init__(self, config: VOModelConfig, norm_layer: NormLayer | None = None, *,
                 camera: CameraConfig | None = None, motion: MotionConfig | None = None) -> None:
        super().__init__()
        self.config = config
        self.error_model: dict[str, Any] | None = None
        """The error model of the checkpoint this VO was loaded from (``mapless.vo.error_model``; set by
        ``load_vo_checkpoint``), None for a fresh network."""
        self.camera = camera
        if (config.derotate or config.refine) and (camera is None or motion is None):
            which = "refine" if config.refine else "derotate"
            raise ValueError(f"a VO model with VOModelConfig.{which} needs the camera and motion configs")
        if config.refine:
            self.base = VOModel(replace(config, refine=False), norm_layer, camera=camera, motion=motion)
            self.base.requires_grad_(False)
            self.base.eval()
        elif config.derotate:
            grid, scale = derotation_grids(config.input_height, config.input_width, camera.hfov_deg,
                                           camera.pitch_deg, motion.turn_deg)
            self.register_buffer("derotation_grid", grid, persistent=False)
            self.register_buffer("derotation_depth_scale", scale, persistent=False)
        if config.refine:  # the rays ``warp`` lifts frame t+1's depth along
            rays = pixel_rays(config.input_width, config.input_height, camera.hfov_deg)
            self.register_buffer("rays", torch.from_numpy(rays).float(), persistent=False)
        self.encoder = build_encoder(config, norm_layer)
        self.feature_hw = feature_size(config.input_height, config.input_width)
        area = self.feature_hw[0] * self.feature_hw[1]
        self.compression = compression_head(self.encoder.out_channels, self.feature_hw, config.compression_channels)
        self.flat_features = self.compression[0].out_channels * area
        emb = config.embedding_dim if config.embedding != "none" else 0
        widths = [self.flat_features] + [config.fc_width] * (config.fc_layers - 1)
        outs = widths[1:] + [EGOMOTION_DIM]
        self.fc = nn.ModuleList(
            nn.Linear(w + (emb if i == 0 or config.embedding == "fc2" else 0), out)
            for i, (w, out) in enumerate(zip(widths, outs))
        )
        self.dropout = nn.Dropout(config.dropout)
        generator = torch.Generator().manual_seed(config.seed)
        self.register_buffer(
            "action_embedding", torch.randn(config.num_actions, config.embedding_dim, generator=generator)
        )

    @classmethod
    def from_config(cls, config: Config, norm_layer: NormLayer | None = None) -> VOModel:
        """``VOModel(config.vo)`` with the camera and motion a derotating model needs."""
        return cls(config.vo, norm_layer, camera=config.camera, motion=config.motion)

    def derotate(self, pair: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The pair with frame t+1 of each turn row warped into frame t's view (``derotation_grids``); forward
        rows and the input tensor are left as they are. Depth (z-depth, normalized as the camera encodes it)
        is rescaled to frame t's axis; invalid (0) and far-clipped (the maximum) readings keep their values."""
        turns = torch.nonzero(action > 0).squeeze(1)
        if turns.numel() == 0:
            return pair
        half = pair.shape[1] // 2
        which = action[turns] - 1
        warped = F.grid_sample(pair[turns, half:], self.derotation_grid[which], mode="bilinear",
                               padding_mode="zeros", align_corners=False)
        channels = pair_channels(self.config.modalities)
        if "depth_t1" in channels:
            c = channels.index("depth_t1") - half
            depth = warped[:, c]
            warped[:, c] = self._redepth(depth, self._metres(depth) * self.derotation_depth_scale[which])
        out = pair.clone()
        out[turns, half:] = warped
        return out

    def _metres(self, depth: torch.Tensor) -> torch.Tensor:
        """Depth readings as the camera encodes them (normalized or metres) -> metres."""
        camera = self.camera
        if not camera.normalize_depth:
            return depth
        return camera.min_depth_m + depth * (camera.max_depth_m - camera.min_depth_m)

    def _depth_top(self) -> float:
        """The far-clipped reading: 1 for normalized depth, else the maximum in metres."""
        return 1.0 if self.camera.normalize_depth else self.camera.max_depth_m

    def _valid_depth(self, depth: torch.Tensor) -> torch.Tensor:
        """Readings that are neither invalid (0) nor far-clipped (the maximum)."""
        return (depth > 0.0) & (depth < self._depth_top())

    def _redepth(self, depth: torch.Tensor, metres: torch.Tensor) -> torch.Tensor:
        """``metres`` encoded as the camera does (clipped to its range) where the reading ``depth`` they came from
        is valid; invalid (0) and far-clipped (the maximum) readings keep their values."""
        camera = self.camera
        if camera.normalize_depth:
            encoded = (metres - camera.min_depth_m) / (camera.max_depth_m - camera.min_depth_m)
        else:
            encoded = metres
        return torch.where(self._valid_depth(depth), encoded.clamp(0.0, self._depth_top()), depth)

    def warp(self, pair: torch.Tensor, egomotion: torch.Tensor) -> torch.Tensor:
        """The pair with frame t re-projected into the view of a camera moved by ``egomotion`` (B, 4) from frame
        t's, through frame t+1's depth (``camera_motion``); frame t+1 and the input tensor are left as they are.

        Each pixel of frame t+1 is lifted to 3-D by its depth (invalid readings as at the far clip, where a step
        moves a point by a fraction of a pixel), moved into frame t's camera and frame t is sampled there
        (bilinear; points outside frame t's view read zeros); frame t's depth is re-expressed on the moved
        camera's axis. With the true egomotion the frames then differ by occlusions, the view frame t does not
        cover and resampling only. Needs a depth channel (modalities 'rgbd' or 'depth')."""
        channels = pair_channels(self.config.modalities)
        half = pair.shape[1] // 2
        c = channels.index("depth_t1") - half
        depth_t1 = pair[:, half + c]
        far = torch.full_like(depth_t1, self.camera.max_depth_m)
        z = torch.where(self._valid_depth(depth_t1), self._metres(depth_t1), far)
        rotation, offset = camera_motion(egomotion.to(pair.dtype), self.camera.pitch_deg)
        points = torch.einsum("bij,bhwj->bhwi", rotation, z[..., None] * self.rays) + offset[:, None, None, :]
        ahead = -points[..., 2]
        visible = ahead > 1e-6
        ahead = torch.where(visible, ahead, torch.ones_like(ahead))
        grid = torch.stack(_sample_positions(points[..., 0], points[..., 1], ahead, self.camera.hfov_deg,
                                             self.config.input_height, self.config.input_width), -1)
        grid = torch.where(visible[..., None], grid, torch.full_like(grid, 2.0))  # behind: outside, zeros
        warped = F.grid_sample(pair[:, :half], grid, mode="bilinear", padding_mode="zeros", align_corners=False)
        depth = warped[:, c]
        # The sampled point, at z-depth s along frame t's ray points / ahead, in the moved camera: rotation^T
        # (s points / ahead - offset); its z-depth there is minus that vector's z component.
        moved = self._metres(depth)[..., None] * points / ahead[..., None] - offset[:, None, None, :]
        warped[:, c] = self._redepth(depth, -(moved * rotation[:, None, None, :, 2]).sum(-1))
        return torch.cat([warped, pair[:, half:]], dim=1)

    def train(self, mode: bool = True) -> VOModel:
        """``nn.Module.train``; a refining model's first pass stays in eval mode (frozen: no dropout)."""
        super().train(mode)
        if self.config.refine:
            self.base.eval()
        return self

    def forward(self, pair: torch.Tensor, action: torch.Tensor | None = None) -> torch.Tensor:
        """(B, C, H, W) float32 pair, (B,) int64 action -> (B, 4) float32 (dx, dy, dz, dyaw)."""
        if action is None and (self.config.embedding != "none" or self.config.derotate):
            need = "de-rotation" if self.config.derotate else f"embedding {self.config.embedding!r}"
            raise ValueError(f"VO {need} needs the action of the pair")
        if self.config.refine:
            with torch.no_grad():
                start = self.base(pair, action)
                if self.training:
                    m, rad = self.config.refine_noise_m, self.config.refine_noise_rad
                    start = start + torch.randn_like(start) * start.new_tensor([m, 0.0, m, rad])
            return compose_egomotion(start, self._head(self.warp(pair, start), action))
        if self.config.derotate:
            pair = self.derotate(pair, action)
        return self._head(pair, action)

    def _head(self, pair: torch.Tensor, action: torch.Tensor | None) -> torch.Tensor:
        """Encoder, compression and FC head on the (already warped) pair."""
        embedding = None
        x = torch.flatten(self.compression(self.encoder(pair)), 1)
        if self.config.embedding != "none":
            embedding = self.action_embedding[action]
        for i, fc in enumerate(self.fc):
            if i > 0:
                x = self.dropout(F.relu(x))
            if embedding is not None and (i == 0 or self.config.embedding == "fc2"):
                x = torch.cat([x, embedding], dim=1)
            x = fc(x)
        return x


VO_CHECKPOINT = CheckpointKind("VO", CHECKPOINT_FORMAT, CHECKPOINT_KEYS, CheckpointError)
"""VO checkpoints, for ``mapless.checkpoint.read_checkpoint``."""


def read_vo_checkpoint(path: str | Path) -> dict[str, Any]:
    """``read_checkpoint(path, VO_CHECKPOINT)``: the state dict, weights-only (a file with pickled objects or code is
    refused), hashes checked, config upgraded. Raises CheckpointError naming the file."""
    return read_checkpoint(path, VO_CHECKPOINT)


def load_vo_checkpoint(path: str | Path, device: str | torch.device = "cpu") -> tuple[VOModel, Config]:
    """The VO model (eval mode, on ``device``) and the full Config of a VO checkpoint (``last.pt``, ``best.pt`` or
    a shipped weights-only copy): ``vo_from_state`` of ``read_vo_checkpoint``."""
    return vo_from_state(read_vo_checkpoint(path), path, device)


def vo_from_state(state: dict[str, Any], path: str | Path,
                  device: str | torch.device = "cpu") -> tuple[VOModel, Config]:
    """The VO model and Config of a checkpoint state already read (``path`` names it in messages). The model's
    ``error_model`` is the checkpoint's; one without gets ``mapless.vo.error_model.CONSERVATIVE_ERROR_MODEL`` and a
    warning naming the file."""
    config = checkpoint_config(state, path)
    model = VOModel.from_config(config)
    load_weights(model, state["model"], path, "VO model")
    model.error_model = stored_error_model(state, path)
    if model.error_model is None:
        warnings.warn(f"{path}: this VO checkpoint stores no error model; the fused odometry weighs it with a "
                      "conservative default (5 cm, 5 cm, 5 crad per step). Measure its own with 'mapless vo "
                      "error-model'", stacklevel=2)
        model.error_model = dict(CONSERVATIVE_ERROR_MODEL)
    return model.to(device).eval(), config
