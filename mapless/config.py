"""Every default of mapless, once: frozen dataclasses per pipeline stage and the named presets.

The numbers of the Habitat Challenge 2021 PointNav ("PointNav-v2") task are the defaults here; each carries its
source in HABITAT_FACTS terms (HC = habitat-challenge, HL = habitat-lab, HS = habitat-sim). Presets differ only in
sizes (resolution, network widths); variants are made with ``dataclasses.replace``::

    import math
from dataclasses import replace
    from mapless.config import CPU
    quiet = replace(CPU, actuation=replace(CPU.actuation, multiplier=0.0))
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, is_dataclass
from typing import Any

from mapless.errors import MaplessError
from mapless.names import COMPRESSIONS, FAMILIES, SPLITS, TEACHERS, TERMINAL_REWARDS, check_aux_tasks


@dataclass(frozen=True)
class CameraConfig:
    """The RGB-D sensor pair (HC-2021 challenge yaml): both sensors share one pose and intrinsics."""

    width: int = 640
    """Image width, pixels."""
    height: int = 360
    """Image height, pixels."""
    hfov_deg: float = 70.0
    """Horizontal field of view; square pixels, so tan(vfov/2) = tan(hfov/2) * height / width."""
    mount_height_m: float = 0.88
    """Camera height above the agent's floor position."""
    pitch_deg: float = -20.0
    """Rotation about the camera's x axis; negative looks down (HC-2021 ORIENTATION [-0.349, 0, 0])."""
    min_depth_m: float = 0.1
    """Depth is clipped to [min_depth_m, max_depth_m] after noise (HL habitat_simulator.py)."""
    max_depth_m: float = 10.0
    """Upper depth clip; also the Redwood model's invalid threshold."""
    normalize_depth: bool = True
    """Map clipped depth to [0, 1] as (d - min) / (max - min), Habitat's NORMALIZE_DEPTH default."""
    near_m: float = 0.01
    """GL near plane (HS sensor default 0.01); only affects which geometry is cut, never depth precision."""
    far_m: float = 100.0
    """GL far plane; pixels that hit nothing read depth 0 as in HS."""

    def __post_init__(self) -> None:
        if self.width < 8 or self.height < 8:
            raise ValueError(f"camera resolution {self.width}x{self.height} is below 8x8")
        if not 1.0 < self.hfov_deg < 179.0:
            raise ValueError(f"camera hfov_deg={self.hfov_deg} outside (1, 179)")
        if not 0 <= self.min_depth_m < self.max_depth_m:
            raise ValueError(f"depth range [{self.min_depth_m}, {self.max_depth_m}] is empty")


@dataclass(frozen=True)
class AgentConfig:
    """The LoCoBot body (HC-2021 AGENT_0)."""

    radius_m: float = 0.18
    """Body radius (HC-2021 AGENT_0.RADIUS). The navigable area keeps ``NavGridConfig.clearance_m`` (0.20 m, what
    Habitat's rebuilt navmesh keeps for this radius) from obstacles."""
    height_m: float = 0.88
    """Body height; obstacles are geometry between max_climb_m and this height above the floor."""


@dataclass(frozen=True)
class MotionConfig:
    """Commanded motion of the discrete actions (HL defaults, HC-2021 TURN_ANGLE)."""

    forward_m: float = 0.25
    """MOVE_FORWARD step length."""
    turn_deg: float = 30.0
    """TURN_LEFT / TURN_RIGHT angle."""


@dataclass(frozen=True)
class ActuationNoiseConfig:
    """PyRobot noisy actuation (HS pyrobot_noisy_controls.py); HABITAT_FACTS section 2."""

    robot: str = "LoCoBot"
    """Noise table robot: 'LoCoBot' or 'LoCoBot-Lite'."""
    controller: str = "Proportional"
    """Noise table controller: 'ILQR', 'Proportional' or 'Movebase'."""
    multiplier: float = 0.5
    """Scale on every truncated sample (means and stdevs); 0 disables actuation noise."""

    def __post_init__(self) -> None:
        if self.robot not in ("LoCoBot", "LoCoBot-Lite"):
            raise ValueError(f"unknown actuation noise robot {self.robot!r}")
        if self.controller not in ("ILQR", "Proportional", "Movebase"):
            raise ValueError(f"unknown actuation noise controller {self.controller!r}")
        if self.multiplier < 0:
            raise ValueError(f"actuation noise multiplier {self.multiplier} < 0")


@dataclass(frozen=True)
class SensorNoiseConfig:
    """RGB Gaussian noise and Redwood depth noise (HS noise_models); HABITAT_FACTS section 3."""

    rgb_intensity: float = 0.1
    """GaussianNoiseModel intensity_constant: per-channel noise sd on [0, 1] intensities; 0 disables."""
    redwood_multiplier: float = 1.0
    """RedwoodDepthNoiseModel noise_multiplier (scales all its Gaussian draws); 0 gives the noise-free depth."""
    redwood_table_layout: str = "v0.1.7"
    """How the 80x80x5 distortion table is indexed: 'v0.1.7' reads it as (80, 100, 4) like HS v0.1.7, the build
    the 2021 challenge ran (cell (yb, xb) bin k at flat yb*400 + xb*4 + k); '80x80x5' is the corrected indexing of
    HS PR #1684 (yb*400 + xb*5 + k)."""
    redwood_table_path: str | None = None
    """Path to the official redwood-depth-dist-model.npy; None uses the package's own fitted table."""
    redwood_enabled: bool = True
    """Apply the Redwood model at all (False: depth is the clean render, only clipped)."""

    def __post_init__(self) -> None:
        if self.redwood_table_layout not in ("v0.1.7", "80x80x5"):
            raise ValueError(f"unknown redwood_table_layout {self.redwood_table_layout!r}")
        if self.rgb_intensity < 0 or self.redwood_multiplier < 0:
            raise ValueError("sensor noise intensities must be >= 0")


@dataclass(frozen=True)
class NavGridConfig:
    """The 2-D navigation grid that replaces Habitat's Recast navmesh."""

    cell_m: float = 0.05
    """Cell size (Recast cell size 0.05 m)."""
    max_climb_m: float = 0.2
    """Geometry lower than this above the floor is walkable (Recast max climb)."""
    max_slope_deg: float = 45.0
    """Triangles steeper than this are not floor."""
    island_radius_min_m: float = 1.5
    """Episodes use islands at least this large (HL pointnav_generator ISLAND_RADIUS_LIMIT)."""
    clearance_m: float = 0.20
    """Distance the agent's centre keeps from every obstacle surface in the body's height band, exactly (not
    counted in cells): Habitat's rebuilt navmesh erodes ceil(0.18 / 0.05) = 4 cells = 0.20 m for the 0.18 m
    LoCoBot (HABITAT_FACTS section 1)."""
    corner_step_deg: float = 15.0
    """Geodesics: each circular corner of the free space (radius ``clearance_m`` around a convex obstacle corner)
    is replaced by a circumscribed polygon with steps of at most this angle; a path around a corner is then longer
    than the exact arc by at most tan(s/2)/(s/2) - 1 of the arc's length (0.6 % at 15 deg: 2 mm per 90 deg turn)."""

    outline_tolerance_m: float = 0.005
    """The obstacle outline (the union of the height band's x-z footprints, ``mapless.scenes.outline``) is
    simplified within this distance: a scan's noise and a furnished mesh's tessellation collapse into the few
    vertices of the free space's shape, and clearances hold to this tolerance. 0 keeps every vertex."""

    max_triangles: int = 5_000_000
    """Meshes with more triangles are refused with a message (decimate them first): preparation memory and time
    grow with the triangles in the height band (about 1M triangles in 3 minutes and 2 GB on one core)."""

    def __post_init__(self) -> None:
        if not self.cell_m > 0 or not self.clearance_m > 0:
            raise ValueError(f"navgrid cell_m={self.cell_m} and clearance_m={self.clearance_m} must be > 0")
        if not 0 <= self.outline_tolerance_m < self.clearance_m / 2:
            raise ValueError(f"navgrid outline_tolerance_m={self.outline_tolerance_m} outside [0, clearance_m / 2)")
        if not 0 < self.corner_step_deg <= 45:
            raise ValueError(f"navgrid corner_step_deg={self.corner_step_deg} outside (0, 45]")


@dataclass(frozen=True)
class TaskConfig:
    """PointNav-v2 episode rules, measures and the RL reward (HC-2021 yaml; HL NavRLEnv)."""

    max_episode_steps: int = 500
    """The episode ends (truncated) after this many steps; STOP counts as a step."""
    success_distance_m: float = 0.36
    """Success: STOP called with geodesic distance to the goal strictly below this."""
    slack_reward: float = -0.01
    """Per-step reward added to the decrease in geodesic distance."""
    success_reward: float = 2.5
    """Terminal reward on success."""
    terminal_reward_measure: str = "success"
    """'success' gives success_reward * Success; 'spl' gives success_reward * SPL (the paper's last stage)."""

    def __post_init__(self) -> None:
        if self.terminal_reward_measure not in TERMINAL_REWARDS:
            raise ValueError(f"unknown terminal_reward_measure {self.terminal_reward_measure!r}")


@dataclass(frozen=True)
class EpisodeGenConfig:
    """Habitat's PointNav episode generator rules (HL pointnav_generator.py defaults)."""

    min_geodesic_m: float = 1.0
    """Shortest accepted geodesic start-goal distance."""
    max_geodesic_m: float = 30.0
    """Longest accepted geodesic distance."""
    max_height_diff_m: float = 0.5
    """Start and goal heights may differ by at most this."""
    ratio_keep_threshold: float = 1.1
    """Pairs with geodesic/euclidean ratio below this are kept with probability 20 (ratio - 0.98)^2."""
    starts_per_goal: int = 10
    """Start samples tried per sampled goal."""
    episodes_per_scene: int = 10
    """Episodes generated per scene of a split."""


@dataclass(frozen=True)
class HouseConfig:
    """The procedural house generator (scenes/procedural.py): sizes, doors, clutter and split seed ranges."""

    min_size_m: float = 5.0
    """Smallest house side."""
    max_size_m: float = 20.0
    """Largest house side (Gibson-like houses reach about 20 m)."""
    wall_height_m: float = 2.6
    """Floor-to-ceiling height."""
    wall_thickness_m: float = 0.12
    """Interior wall thickness (exterior walls are 1.5x)."""
    min_room_m: float = 2.4
    """Smallest room side produced by the space partition."""
    door_width_m: tuple[float, float] = (0.8, 1.2)
    """Uniform range of doorway widths; 0.8 m leaves 0.4 m of navigable width for a 0.18 m agent."""
    extra_door_prob: float = 0.3
    """Probability of a doorway between adjacent rooms beyond the spanning tree (loops)."""
    furniture_per_m2: float = 0.12
    """Furniture pieces per square metre of room floor."""
    clutter_per_m2: float = 0.08
    """Small clutter objects per square metre of room floor."""
    texture_px: int = 128
    """Side of each procedural texture layer."""
    split_seeds: tuple[tuple[int, int], ...] = ((0, 1_000_000), (1_000_000, 1_100_000), (1_100_000, 1_200_000))
    """Disjoint [start, stop) seed ranges of the train, val and test splits."""

    def seed_range(self, split: str) -> tuple[int, int]:
        """The [start, stop) house seeds of a split."""
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; expected one of {', '.join(SPLITS)}")
        return self.split_seeds[SPLITS.index(split)]


@dataclass(frozen=True)
class VOModelConfig:
    """The visual odometry network (PAPER.md section 2.3; rpartsey/pointgoal-navigation ``VONetV3``).

    Defaults are the paper's model. Its "180x360" input is ambiguous: 360x640 halved is 180x320, the official
    configs say ``in_height 180, in_width 320``, and 180x360 would change the aspect ratio; mapless resizes the
    360x640 pair to 180x320, keeping 16:9.
    """

    encoder: str = "resnet50"
    """'resnet18', 'resnet50' (habitat's blocks, see mapless/nets/resnet.py) or 'tiny' (BasicBlock [1, 1, 1, 1])."""
    base_planes: int = 32
    """Stem width; 32 is habitat's half width. GroupNorm uses base_planes // 2 groups (habitat's ngroups)."""
    input_height: int = 180
    """Height the frame pair is resized to before the encoder, pixels."""
    input_width: int = 320
    """Width the frame pair is resized to before the encoder, pixels."""
    modalities: str = "rgbd"
    """Frames fed to the encoder: 'rgbd' (8 channels), 'depth' (2) or 'rgb' (6); order in vo/model.py stack_pair."""
    embedding: str = "fc2"
    """Frozen action embedding: 'none', 'fc1' (concatenated to the first FC input, the paper's 1FC) or 'fc2'
    (concatenated to every FC input, the paper's 2FC; the same as 'fc1' when fc_layers is 1)."""
    embedding_dim: int = 16
    """Length of the frozen per-action embedding vector (paper: 16)."""
    fc_layers: int = 2
    """Linear layers in the head, the last one giving the 4 outputs (paper: 2; the official code has 3)."""
    fc_width: int = 512
    """Output width of every hidden FC layer (not stated in the paper; 512 in the official configs)."""
    dropout: float = 0.2
    """Dropout probability on the hidden FC activations between FC layers; never on the action embedding."""
    compression_channels: int | None = None
    """Output channels of the 3x3 conv + GroupNorm(1) + ReLU compression before flatten; None picks habitat's
    rule round(2048 / (h * w)) for the encoder's (h, w) output map (flattened size about 2048)."""
    num_actions: int = 3
    """Embedded actions: 0 MOVE_FORWARD, 1 TURN_LEFT, 2 TURN_RIGHT (env actions 1..3 minus 1; STOP has no pair)."""
    seed: int = 0
    """Seed of the N(0, 1) draw of the frozen action embedding."""
    derotate: bool = False
    """De-rotate frame t+1 of a turn pair by the turn's commanded yaw (``MotionConfig.turn_deg``) before the
    encoder, so a turn pair differs only by its actuation noise, as a forward pair does (a depth-free homography
    of the camera's pure rotation; ``mapless.vo.model.derotation_grids``). Not in the paper: on in the cpu preset
    (the shipped VO's), off in the others (``vo train --derotate`` turns it on; a checkpoint's own config decides
    when it is loaded): without it the early fusion must match content shifted by 30 deg of a 70 deg
    view. Changes no weight, so a plain checkpoint can seed a derotating fine-tune (``vo train --init``)."""
    refine: bool = False
    """A second, refining pass (``mapless.vo.model.VOModel``, beyond the paper; off in the presets, ``vo train
    --refine``): a frozen copy of this network without ``refine`` (``VOModel.base``, with this config's
    ``derotate``) estimates the step, frame t is re-projected into the view of the camera
    at that estimate through frame t+1's depth (``VOModel.warp``), and this network estimates the small motion
    left between the aligned frames, composed onto the first estimate. Needs a depth channel. A plain checkpoint
    seeds both passes (``vo train --init``), the refining head's last layer zeroed so training starts from the
    first estimate."""
    refine_noise_m: float = 0.015
    """Training only (like dropout): the standard deviation in metres of Gaussian noise added to the first
    estimate's dx and dz before the warp, so the refining pass sees at least the first pass's validation errors,
    not its (smaller) errors on its own training pairs."""
    refine_noise_rad: float = 0.008
    """As ``refine_noise_m`` for the first estimate's dyaw, in radians."""

    def __post_init__(self) -> None:
        if self.encoder not in ("resnet18", "resnet50", "tiny"):
            raise ValueError(f"unknown VO encoder {self.encoder!r}; expected 'resnet18', 'resnet50' or 'tiny'")
        if self.modalities not in ("rgbd", "depth", "rgb"):
            raise ValueError(f"unknown VO modalities {self.modalities!r}; expected 'rgbd', 'depth' or 'rgb'")
        if self.embedding not in ("none", "fc1", "fc2"):
            raise ValueError(f"unknown VO embedding {self.embedding!r}; expected 'none', 'fc1' or 'fc2'")
        if self.base_planes < 2 or self.base_planes % 2:
            raise ValueError(f"VO base_planes={self.base_planes} must be even and >= 2 (GroupNorm base_planes // 2)")
        if self.input_height < 8 or self.input_width < 8:
            raise ValueError(f"VO input {self.input_height}x{self.input_width} is below 8x8")
        if self.fc_layers < 1 or self.fc_width < 1 or self.embedding_dim < 1 or self.num_actions < 1:
            raise ValueError("VO fc_layers, fc_width, embedding_dim and num_actions must be >= 1")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"VO dropout {self.dropout} outside [0, 1)")
        if self.compression_channels is not None and self.compression_channels < 1:
            raise ValueError(f"VO compression_channels={self.compression_channels} must be >= 1 or None")
        if self.refine and self.modalities == "rgb":
            raise ValueError("VO refine needs depth (modalities 'rgbd' or 'depth'), got 'rgb'")
        if not (self.refine_noise_m >= 0.0 and self.refine_noise_rad >= 0.0):
            raise ValueError(f"VO refine_noise_m={self.refine_noise_m} and refine_noise_rad={self.refine_noise_rad} "
                             "must be >= 0")

    @property
    def in_channels(self) -> int:
        """Channels of the stacked frame pair: 2 x (3 rgb + 1 depth), 2 x 1 or 2 x 3."""
        return {"rgbd": 8, "depth": 2, "rgb": 6}[self.modalities]


@dataclass(frozen=True)
class VOTrainConfig:
    """Training of the VO model (PAPER.md section 2.3; ``mapless.vo.train``): Adam, batch 32, plain MSE on the
    egomotion, early stopping on the validation loss."""

    lr: float = 1e-4
    """Adam learning rate (paper: 1e-4, no schedule stated, none used)."""
    batch_size: int = 32
    """Pairs per optimizer step *per process*; under DDP the effective batch is batch_size x WORLD_SIZE (the paper
    does not say whether its 32 is per GPU)."""
    epochs: int = 50
    """Upper bound on training epochs (paper: 50; 90 for its 5M-pair row)."""
    patience: int = 5
    """Early stopping: stop after this many consecutive epochs without a new best validation loss (the paper stops
    early on val loss without giving a patience)."""
    min_delta: float = 0.0
    """An epoch's validation loss is a new best only if it is below the best so far minus this."""
    flip_p: float = 0.5
    """Per-pair probability of the Flip augmentation (0 disables it; 0.5 = "the original plus one flipped copy")."""
    swap_p: float = 0.0
    """Per-turn probability of the Swap augmentation; off by default because Swap alone hurt in the paper (Table 1
    r8 vs r6), though Flip+Swap (0.5, 0.5) is its best at 1.5M pairs."""
    rotation_weight: float = 1.0
    """Weight of the dyaw term in the training MSE, ``mean(dx^2 + dy^2 + dz^2 + w dyaw^2) / 4`` of the errors in
    metres and radians; 1 is the paper's plain MSE. Per-step yaw errors are ~10x smaller in radians than the
    translation errors in metres, so the plain MSE spends little of the network on heading, which the agent
    integrates over the whole episode (a heading error moves the goal by the remaining distance times it)."""
    val_tta: bool = False
    """Also report validation MAE with test-time ensembling (Flip + Swap); costs about 3x a plain validation."""
    checkpoint_every: int = 1000
    """Write ``last.pt`` every this many optimizer steps (and at every epoch end)."""
    log_every: int = 50
    """Log the training loss every this many optimizer steps."""
    num_workers: int = 0
    """DataLoader worker processes per rank."""
    bf16: bool = False
    """Run the training forward pass under bfloat16 autocast (weights, optimizer and loss stay float32): measured
    2x faster steps on CPUs with AMX-BF16 and 1.6x with AVX512-BF16, but ~14x *slower* on an AVX2-only CPU, where
    oneDNN emulates bf16 (``vo train`` warns there); validation always runs in float32."""
    seed: int = 0
    """Base seed: shuffling uses it as is (equal on every rank); dropout and augmentation use seed + rank."""

    def __post_init__(self) -> None:
        if self.lr < 0 or self.batch_size < 1 or self.epochs < 0 or self.patience < 1 or self.min_delta < 0:
            raise ValueError("VO training needs lr >= 0, batch_size >= 1, epochs >= 0, patience >= 1, min_delta >= 0")
        if not 0.0 < self.rotation_weight < float("inf"):
            raise ValueError(f"VO rotation_weight={self.rotation_weight} must be a positive finite number")
        if not (0.0 <= self.flip_p <= 1.0 and 0.0 <= self.swap_p <= 1.0):
            raise ValueError(f"VO flip_p={self.flip_p} and swap_p={self.swap_p} must lie in [0, 1]")
        if self.checkpoint_every < 1 or self.log_every < 1 or self.num_workers < 0:
            raise ValueError("VO checkpoint_every and log_every must be >= 1 and num_workers >= 0")


@dataclass(frozen=True)
class VODataConfig:
    """The VO pair dataset (PAPER.md section 2.5; written and read by ``mapless.vo.data``).

    Pairs are sampled along oracle trajectories under the full PointNav-v2 noise: each non-STOP step is kept with
    probability ``fraction(split)``. Houses are drawn uniformly from the first ``num_scenes(split)`` houses of the
    split, ``episodes_per_house`` episodes each. The collection seed is an argument of ``collect``, recorded in
    the manifest, not a field here.
    """

    fraction_train: float = 0.2
    """Probability that a step of a train trajectory becomes a pair (paper: 20 % of the pairs)."""
    fraction_val: float = 0.75
    """Probability for val (and test) trajectories (paper: 75 %)."""
    pairs_per_shard: int = 250
    """Pairs per shard file (the paper preset's 250 keep its 640x360 shards near 1 GB; the cpu preset writes 1000,
    109 MB at 160x90 with depth compression, 148 MB without: ``mapless.vo.shards.bytes_per_pair``)."""
    oracle: str = "planner"
    """Trajectory oracle: 'planner' (HeuristicPlanner, the paper's) or 'follower' (ShortestPathFollower)."""
    families: tuple[str, ...] = ("apartment",)
    """Procedural house families; each house draws one uniformly."""
    train_scenes: int = 1000
    """Train pairs come from the first this many houses of the train split (Gibson 4+ train has 72)."""
    val_scenes: int = 100
    """Houses of the val (and test) pairs (Gibson 4+ val has 14)."""
    episodes_per_house: int = 5
    """Consecutive episodes run in one house before the next house is drawn."""
    depth_encoding: str = "uint16"
    """Stored depth: 'uint16' = round(65535 d / d_max), d_max = 1 for normalized depth (else max_depth_m), maximum
    error d_max / 131070 (7.6e-6 of the range: 0.076 mm of the 9.9 m normalized range); 'float32' is exact."""
    compression: str = "depth"
    """Lossless gzip of shard members (``mapless.vo.shards``): 'depth' (the depth frames: 109 KB instead of 148 KB
    per cpu pair, decoded at ~0.2 ms a frame), 'all' (RGB too, which the camera noise leaves at ~92 % of its size),
    'none' (plain .npy, the format before). Storage only: datasets that differ only here hold the same pairs."""

    def __post_init__(self) -> None:
        for name in ("fraction_train", "fraction_val"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ValueError(f"VO data {name}={getattr(self, name)} outside (0, 1]")
        if min(self.pairs_per_shard, self.train_scenes, self.val_scenes, self.episodes_per_house) < 1:
            raise ValueError("VO data pairs_per_shard, train_scenes, val_scenes and episodes_per_house must be >= 1")
        if self.oracle not in ("planner", "follower"):
            raise ValueError(f"unknown VO data oracle {self.oracle!r}; expected 'planner' or 'follower'")
        if not self.families or any(f not in FAMILIES for f in self.families):
            raise ValueError(f"VO data families {self.families!r} must be a non-empty subset of {', '.join(FAMILIES)}")
        if self.depth_encoding not in ("uint16", "float32"):
            raise ValueError(f"unknown VO data depth_encoding {self.depth_encoding!r}; expected 'uint16' or 'float32'")
        if self.compression not in COMPRESSIONS:
            raise ValueError(f"unknown VO data compression {self.compression!r}; expected 'none', 'depth' or 'all'")

    def fraction(self, split: str) -> float:
        """Keep probability of a step of ``split``'s trajectories."""
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; expected one of {', '.join(SPLITS)}")
        return self.fraction_train if split == "train" else self.fraction_val

    def num_scenes(self, split: str) -> int:
        """How many houses (the first of the split's seed range) ``split``'s pairs come from."""
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; expected one of {', '.join(SPLITS)}")
        return self.train_scenes if split == "train" else self.val_scenes


@dataclass(frozen=True)
class PolicyModelConfig:
    """The navigation policy network (DESIGN.md "Navigation policy"; HABITAT_FACTS section 5e, HL
    ``PointNavResNetPolicy``): depth (or RGB-D) ResNet encoder, compression conv, visual FC, goal and previous-action
    embeddings, a multi-layer LSTM and actor / critic heads. Defaults are habitat's ResNet-50 / LSTM 2x512."""

    encoder: str = "resnet50"
    """'resnet50', 'resnet18' (habitat's blocks) or 'tiny' (BasicBlock [1, 1, 1, 1], the cpu policy; the same builder
    as the VO's 'tiny')."""
    base_planes: int = 32
    """Stem width; 32 is habitat's half width; GroupNorm with base_planes // 2 groups."""
    modalities: str = "depth"
    """Visual input: 'depth' (habitat's DD-PPO PointNav policy) or 'rgbd' (rgb / 255 and depth on channels)."""
    resize_shortest_edge: int = 256
    """Frames are resized (area interpolation) so their shorter side has this many pixels (HL ResizeShortestEdge)."""
    center_crop: tuple[int, int] | None = (256, 256)
    """(height, width) centre crop after the resize (HL CenterCropper); None keeps the whole resized frame."""
    avg_pool: int = 2
    """Average-pooling factor before the encoder (habitat: 2, so 256 -> 128); 1 disables it."""
    hidden_size: int = 512
    """Width of the visual FC output (habitat: 512)."""
    goal_embedding_dim: int = 32
    """Linear(3, dim) on the polar goal (rho, cos phi, sin phi) (habitat's ``tgt_embeding``)."""
    action_embedding_dim: int = 32
    """nn.Embedding(5, dim) on the previous action + 1 (0 = episode start)."""
    rnn_hidden: int = 512
    """LSTM hidden size (habitat: 512)."""
    rnn_layers: int = 2
    """LSTM layers (habitat: 2)."""
    blind: bool = False
    """Zero the visual input (the 'blind' row: what the policy does from the goal and its previous actions alone),
    in training and wherever the checkpoint is evaluated; the network keeps its shape, so a blind and a sighted run
    differ in nothing else."""

    def __post_init__(self) -> None:
        if self.encoder not in ("resnet50", "resnet18", "tiny"):
            raise ValueError(f"unknown policy encoder {self.encoder!r}; expected 'resnet50', 'resnet18' or 'tiny'")
        if self.modalities not in ("depth", "rgbd"):
            raise ValueError(f"unknown policy modalities {self.modalities!r}; expected 'depth' or 'rgbd'")
        if self.base_planes < 2 or self.base_planes % 2:
            raise ValueError(f"policy base_planes={self.base_planes} must be even and >= 2")
        if self.resize_shortest_edge < 8 or self.avg_pool < 1:
            raise ValueError("policy resize_shortest_edge must be >= 8 and avg_pool >= 1")
        if self.center_crop is not None and (len(self.center_crop) != 2 or min(self.center_crop) < 8):
            raise ValueError(f"policy center_crop={self.center_crop} must be None or (height, width) >= 8")
        if min(self.hidden_size, self.goal_embedding_dim, self.action_embedding_dim, self.rnn_hidden,
               self.rnn_layers) < 1:
            raise ValueError("policy hidden_size, embedding dims, rnn_hidden and rnn_layers must be >= 1")

    @property
    def in_channels(self) -> int:
        """Channels of the visual input: 1 (depth) or 4 (rgb + depth)."""
        return 1 if self.modalities == "depth" else 4

    def input_size(self, height: int, width: int) -> tuple[int, int]:
        """(h, w) the encoder sees for camera frames of (height, width): resize, crop, pool."""
        scale = self.resize_shortest_edge / min(height, width)
        h, w = int(height * scale), int(width * scale)
        if self.center_crop is not None:
            h, w = min(h, self.center_crop[0]), min(w, self.center_crop[1])
        return h // self.avg_pool, w // self.avg_pool


@dataclass(frozen=True)
class PolicyTrainConfig:
    """Policy training (``mapless.policy.train``): imitation warm start (behaviour cloning, DAgger) of the oracle,
    then PPO / DD-PPO with habitat's hyper-parameters (HABITAT_FACTS section 5a/5c, HL-2021 ddppo_pointnav.yaml)."""

    num_envs: int = 4
    """Environments per rank (HL: NUM_ENVIRONMENTS 4)."""
    envs_per_worker: int = 1
    """Environments hosted by each vector-env worker process."""
    rollout_steps: int = 128
    """Steps per environment per update (HL-2021: num_steps 128)."""
    ppo_epochs: int = 2
    """Passes over each rollout (HL: ppo_epoch 2)."""
    num_mini_batches: int = 2
    """Mini-batches per pass, split over environments so every sequence stays whole (HL: 2)."""
    lr: float = 2.5e-4
    """Adam learning rate of PPO (HL: 2.5e-4)."""
    linear_lr_decay: bool = False
    """PPO's rate decays linearly to 0 over the stage: each update runs at lr x (1 - env steps so far / ppo_steps)
    (HL's use_linear_lr_decay: off in its DD-PPO PointNav config, on in ppo_pointnav.yaml). A resume may switch it
    on for the rest of a run."""
    adam_eps: float = 1e-5
    """Adam epsilon (HL: 1e-5)."""
    clip: float = 0.2
    """PPO ratio clip and value clip (HL: clip_param 0.2)."""
    value_coef: float = 0.5
    """Weight of the value loss (HL: 0.5)."""
    entropy_coef: float = 0.01
    """Weight of the entropy bonus (HL: 0.01)."""
    max_grad_norm: float = 0.2
    """Gradient-norm clip (HL DD-PPO: 0.2)."""
    gamma: float = 0.99
    """Discount (HL: 0.99)."""
    gae_lambda: float = 0.95
    """GAE lambda (HL: tau 0.95)."""
    normalize_advantage: bool = False
    """Normalise advantages per mini-batch (HL DD-PPO: False)."""
    sync_frac: float = 0.6
    """DD-PPO pre-emption: once this fraction of ranks has finished its rollout, the others stop theirs early
    (but never before a quarter of rollout_steps) (HL: sync_frac 0.6)."""
    expert: str = "planner"
    """Oracle imitated in the warm start: 'planner' (HeuristicPlanner) or 'follower' (ShortestPathFollower)."""
    il_lr: float = 5e-4
    """Adam learning rate of the imitation stages (not from the paper: the warm start is mapless's addition)."""
    il_epochs: int = 2
    """Passes over the imitation buffer per update."""
    il_buffer_rollouts: int = 4
    """Imitation trains on the last this-many rollouts (DAgger's aggregation, bounded)."""
    dagger_beta_start: float = 1.0
    """DAgger: probability of executing the expert's action at the start of the dagger stage..."""
    dagger_beta_end: float = 0.0
    """...decaying linearly to this at the end of the stage (bc executes the expert always)."""
    il_value_loss: bool = True
    """Also fit the critic to GAE returns during imitation, so PPO starts with a trained critic."""
    bc_steps: int = 200_000
    """Environment steps (all ranks) of the bc stage."""
    dagger_steps: int = 1_000_000
    """Environment steps of the dagger stage."""
    ppo_steps: int = 2_000_000
    """Environment steps of the ppo stage (the paper: 2.5e9 on 64 GPUs)."""
    train_episodes: int = 10_000
    """Training episodes generated over the train houses (10 per house)."""
    checkpoint_every: int = 20
    """Write ``last.pt`` every this many updates (and at the end of a stage)."""
    log_every: int = 1
    """Log every this many updates."""
    torch_threads: int = 0
    """Intra-op threads of the trainer process (0 keeps torch's default). On a small CPU whose cores also run the
    env workers, 1 avoids oversubscription (measured 5x faster PPO updates on 2 busy cores)."""
    goal_noise_fraction: float = 0.0
    """Fraction of training episodes whose tracked goal is moved by a noisy egomotion (each motion step's true
    egomotion plus Gaussian noise of ``goal_noise_sd``), so the policy learns to live with odometry error; 0 trains
    on true egomotion only (the paper's policy). The env, the reward and the metrics stay exact."""
    goal_noise_sd: tuple[float, float, float] = (0.012, 0.012, 0.0015)
    """Per-step standard deviations of the added noise: lateral x (m), forward z (m), yaw (rad). The default is
    matched to the fused odometry: about twice its per-step error on val pairs (``mapless vo eval --odometry fused``:
    0.4-1.0 cm, 0.03-0.05 crad mean absolute, plus rare outliers), which gives its ~0.12 m mean localization error
    at the end of a test episode (~70 steps). The paper-style learned VO errs ~3x more in translation and ~30x in
    yaw (3-4 cm, 1-2 crad): (0.03, 0.03, 0.02) imitates it."""
    update_threads: int = 0
    """Intra-op threads of the gradient step (the env workers are idle then); 0 keeps ``torch_threads``. The rollout
    goes back to ``torch_threads``. Thread counts change float summation order, not the maths."""
    teacher: str = "none"
    """A privileged teacher inside PPO (kickstarting, Schmitt et al. 2018): 'oracle' (the shortest-path follower) or
    'planner' (the heuristic planner) acts on the env's true state at the student's own states, and the ppo loss
    adds ``teacher_coef`` x the cross-entropy of the policy to its action; 'none': plain PPO."""
    teacher_coef: float = 1.0
    """Weight of the teacher's cross-entropy at the start of the stage..."""
    teacher_coef_end: float = 0.0
    """...annealed linearly to this over ``teacher_anneal_steps`` env steps of the stage, then kept."""
    teacher_anneal_steps: int = 0
    """Env steps of the anneal (0: the weight stays ``teacher_coef``)."""
    teacher_margin_m: float = 0.0
    """0: the teacher names one action (cross-entropy to it). > 0: a set-valued teacher: it accepts its own action
    and every motion whose best "turns, then forward" primitive ends within this many metres of the best one's
    geodesic distance (``mapless.task.oracles.acceptable_actions``; turns cost no path length), and the term is
    -log of the policy's probability of the whole set, so equally good choices are not pushed apart."""
    aux_tasks: tuple[str, ...] = ()
    """Auxiliary losses on the belief (``mapless.policy.auxiliary``, Ye et al. 2020): any of 'inverse_dynamics',
    'temporal_distance', 'cpc_a'; empty: none."""
    aux_coef: float = 0.1
    """Weight of each auxiliary loss in the total."""
    aux_hidden: int = 128
    """Hidden width of the auxiliary heads' MLPs."""
    cpc_steps: int = 4
    """Actions CPC|A predicts ahead."""
    seed: int = 0
    """Base seed: model init, environment seeds (+ rank) and action sampling."""

    def __post_init__(self) -> None:
        if self.teacher not in TEACHERS:
            raise ValueError(f"unknown teacher {self.teacher!r}; expected 'none', 'oracle' or 'planner'")
        if not (math.isfinite(self.teacher_coef) and math.isfinite(self.teacher_coef_end)
                and self.teacher_coef >= 0 and self.teacher_coef_end >= 0) or self.teacher_anneal_steps < 0:
            raise ValueError(f"policy teacher_coef={self.teacher_coef}, teacher_coef_end={self.teacher_coef_end} "
                             f"must be finite and >= 0, teacher_anneal_steps={self.teacher_anneal_steps} >= 0")
        if not (math.isfinite(self.teacher_margin_m) and self.teacher_margin_m >= 0) or (
                self.teacher_margin_m > 0 and self.teacher == "none"):
            raise ValueError(f"policy teacher_margin_m={self.teacher_margin_m} must be finite and >= 0, and > 0 "
                             f"only with a teacher (teacher={self.teacher!r})")
        check_aux_tasks(self.aux_tasks)
        if not (math.isfinite(self.aux_coef) and self.aux_coef >= 0) or self.aux_hidden < 1 or self.cpc_steps < 1:
            raise ValueError(f"policy aux_coef={self.aux_coef} must be finite and >= 0, aux_hidden={self.aux_hidden} "
                             f"and cpc_steps={self.cpc_steps} >= 1")
        if not 0.0 <= self.goal_noise_fraction <= 1.0:
            raise ValueError(f"policy goal_noise_fraction={self.goal_noise_fraction} must be in [0, 1]")
        if len(self.goal_noise_sd) != 3 or min(self.goal_noise_sd) < 0:
            raise ValueError(f"policy goal_noise_sd={self.goal_noise_sd} must be 3 values >= 0 (x m, z m, yaw rad)")
        if self.torch_threads < 0 or self.update_threads < 0:
            raise ValueError(f"policy torch_threads={self.torch_threads} and update_threads={self.update_threads} "
                             "must be >= 0")
        if min(self.num_envs, self.envs_per_worker, self.rollout_steps, self.ppo_epochs, self.num_mini_batches,
               self.il_epochs, self.il_buffer_rollouts, self.checkpoint_every, self.log_every,
               self.train_episodes) < 1:
            raise ValueError("policy training counts (num_envs, rollout_steps, epochs, ...) must be >= 1")
        if self.num_mini_batches > self.num_envs:
            raise ValueError(f"num_mini_batches={self.num_mini_batches} > num_envs={self.num_envs}")
        if self.expert not in ("planner", "follower"):
            raise ValueError(f"unknown expert {self.expert!r}; expected 'planner' or 'follower'")
        if not (0 <= self.dagger_beta_end <= 1 and 0 <= self.dagger_beta_start <= 1 and 0 < self.sync_frac <= 1):
            raise ValueError("dagger betas must lie in [0, 1] and sync_frac in (0, 1]")
        if min(self.lr, self.il_lr, self.clip, self.max_grad_norm, self.adam_eps) <= 0:
            raise ValueError("policy lr, il_lr, clip, max_grad_norm and adam_eps must be > 0")
        if min(self.bc_steps, self.dagger_steps, self.ppo_steps) < 0:
            raise ValueError("policy stage step budgets must be >= 0")


@dataclass(frozen=True)
class OdometryConfig:
    """The agent's odometry beyond the learned VO (``mapless.odometry``; DESIGN.md "Odometry"): depth
    undistortion, the wall points of a frame, planar point-to-plane MAP ICP and the priors it is regularised by."""

    calibration: str = "sensor"
    """Depth-distortion table the ICP undoes: 'sensor' (the one ``sensor_noise`` renders with: a calibrated
    camera), 'fit' (the package's fitted table), 'none' (no undistortion) or a path to an (80, 80, 5) / (80, 400)
    .npy table."""
    calibration_layout: str | None = None
    """How the camera indexes that table ('v0.1.7' or '80x80x5'); None: ``sensor_noise.redwood_table_layout``."""
    edge_fraction: float = 0.15
    """A depth block whose 4-neighbour is nearer or farther than this fraction of its depth is a depth edge.
    (This and the other ICP numbers below marked "train" were chosen on 1,000 train pairs of seed 1, never on val.)"""
    normal_window: int = 3
    """Normals are fitted over this many blocks (2x2 pixels each) square, centred; blocks with a depth edge or an
    invalid block within it are dropped. Odd, >= 3 (train: 3 beats 5 and 7 for the fused odometry)."""
    max_plane_rms_sigmas: float = 1.5
    """Blocks whose neighbourhood lies farther from its plane (rms) than this many point sds (corners, clutter)
    are dropped (train: 1.5 and 3 equal; 1.5 keeps noise-free frames exact)."""
    max_normal_y: float = 0.3
    """Points whose unit normal has |y| above this (floor, ceiling, table tops) constrain no planar motion."""
    min_height_m: float = 0.05
    """Points lower than this above the floor are dropped (the floor and its junction with the walls)."""
    max_points: int = 4000
    """At most this many points per frame (evenly subsampled beyond; the cpu preset's 160x90 gives <= 3,500)."""
    point_sd_m: float = 0.01
    """Floor on a point's sd along its normal, added in quadrature to the depth noise (train: 1 cm beats 5 mm)."""
    min_points: int = 60
    """Fewer matched points than this (walls closer than min depth, empty views, invalid depth) return the prior."""
    iterations: int = 8
    """Gauss-Newton iterations of the ICP (train: 8 as good as 12)."""
    max_correspondence_m: float = 0.25
    """Correspondence distance of the first iteration ..."""
    min_correspondence_m: float = 0.06
    """... shrinking geometrically to this by the last third of the iterations."""
    normal_compat_deg: float = 30.0
    """Matched points' horizontal normals may differ by at most this angle."""
    huber_sigmas: float = 1.5
    """Huber threshold of the point-to-plane residuals, in the residual's sd."""
    gate_sigmas: float = 8.0
    """An ICP result whose Mahalanobis distance from the prior exceeds this returns the prior (train: at 8 it
    returned the prior only where the geometric ICP was wrong; the fused one's gated results were all better)."""
    gate_retry: bool = True
    """Fused odometry: where the ICP started from the learned VO is gated, run it once more from the VO's
    estimate with the VO's covariance plus the actuation noise's (``action_prior``) as prior and gate, and take that
    result when it passes (status 'retry:icp'); else the VO's estimate. Chosen on val trajectories of the heuristic
    planner, where the VO was the wrong one at most gated steps (docs/EXPERIMENTS.md, "Odometry"). False: the VO's
    estimate at once."""
    collision_sd_m: float = 0.1
    """A collision stops a MOVE_FORWARD anywhere between 0 and forward_m: this sd along the heading is added in
    quadrature to the action-mean prior's (the actuation noise alone does not expect it) and to the gate of the
    fused odometry (the learned VO's covariance, which holds its errors on collisions, stays its MAP prior)."""

    def __post_init__(self) -> None:
        if self.calibration_layout not in (None, "v0.1.7", "80x80x5"):
            raise ValueError(f"unknown odometry calibration_layout {self.calibration_layout!r}")
        if not 0.0 < self.min_correspondence_m <= self.max_correspondence_m:
            raise ValueError("odometry needs 0 < min_correspondence_m <= max_correspondence_m")
        if self.normal_window < 3 or self.normal_window % 2 == 0:
            raise ValueError(f"odometry normal_window={self.normal_window} must be odd and >= 3")
        if min(self.iterations, self.min_points, self.max_points) < 1:
            raise ValueError("odometry iterations, min_points and max_points must be >= 1")
        if min(self.edge_fraction, self.point_sd_m, self.max_plane_rms_sigmas, self.huber_sigmas,
               self.gate_sigmas, self.collision_sd_m) <= 0 or not 0 < self.max_normal_y < 1:
            raise ValueError("odometry thresholds, sds and scales must be > 0 and max_normal_y in (0, 1)")


@dataclass(frozen=True)
class DecodeConfig:
    """How the navigating agent (``mapless.agent.PolicyAgent``) turns the policy's action distribution into an
    action: the argmax (or a sample, ``mapless eval --sample``), and a way out of a deterministic dead end."""

    unstick_after: int = 0
    """After this many MOVE_FORWARDs that the agent's own odometry says were blocked, with no forward that moved
    in between, an argmax MOVE_FORWARD becomes a turn (the policy's likelier one, kept until a forward moves again).
    A policy trained with sampled actions rarely meets a dead end (a sample soon turns away), so nothing taught its
    argmax to leave one: without this, an argmax agent pressed against furniture stays there to the step limit.
    0: off (the paper's agent)."""
    blocked_fraction: float = 0.2
    """A MOVE_FORWARD is blocked when its estimated translation is below this fraction of ``motion.forward_m``
    (a free forward moves at least 13 cm of its 25: the actuation noise's along-heading error is clipped at
    -11.7 cm; a collision stops the step anywhere along it)."""

    def __post_init__(self) -> None:
        if self.unstick_after < 0 or not 0.0 < self.blocked_fraction < 1.0:
            raise ValueError("decode.unstick_after must be >= 0 and decode.blocked_fraction in (0, 1)")


@dataclass(frozen=True)
class Config:
    """One whole mapless configuration; presets below, variants by ``dataclasses.replace``."""

    name: str = "paper"
    """Preset name (recorded in every output)."""
    camera: CameraConfig = field(default_factory=CameraConfig)
    agent: AgentConfig = field(default_factory=AgentConfig)
    motion: MotionConfig = field(default_factory=MotionConfig)
    actuation: ActuationNoiseConfig = field(default_factory=ActuationNoiseConfig)
    sensor_noise: SensorNoiseConfig = field(default_factory=SensorNoiseConfig)
    navgrid: NavGridConfig = field(default_factory=NavGridConfig)
    task: TaskConfig = field(default_factory=TaskConfig)
    episodes: EpisodeGenConfig = field(default_factory=EpisodeGenConfig)
    houses: HouseConfig = field(default_factory=HouseConfig)
    vo: VOModelConfig = field(default_factory=VOModelConfig)
    vo_train: VOTrainConfig = field(default_factory=VOTrainConfig)
    vo_data: VODataConfig = field(default_factory=VODataConfig)
    policy: PolicyModelConfig = field(default_factory=PolicyModelConfig)
    policy_train: PolicyTrainConfig = field(default_factory=PolicyTrainConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    decode: DecodeConfig = field(default_factory=DecodeConfig)

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (JSON-serialisable) of every field."""
        return asdict(self)


PAPER = Config()
"""The paper's sizes: 640x360 RGB-D camera, half-width ResNet-50 VO on the pair resized to 180x320 (GPU users)."""

CPU = Config(
    name="cpu",
    camera=CameraConfig(width=160, height=90),
    vo=VOModelConfig(encoder="resnet18", input_height=90, input_width=160, derotate=True),
    vo_data=VODataConfig(pairs_per_shard=1000),
    task=TaskConfig(terminal_reward_measure="spl"),
    policy=PolicyModelConfig(encoder="tiny", base_planes=8, resize_shortest_edge=64, center_crop=None, avg_pool=1,
                             hidden_size=256, rnn_hidden=256),
    policy_train=PolicyTrainConfig(num_envs=6, envs_per_worker=3, rollout_steps=64, num_mini_batches=2,
                                   il_epochs=1, il_buffer_rollouts=2, torch_threads=1, update_threads=2),
)
"""Laptop scale, 16:9 at 160x90: everything here is measured and shipped at this size, with the shipped checkpoints'
configs (VO: half-width ResNet-18 on the frames at camera size, turns de-rotated; policy: depth at 113x64, the whole
16:9 frame, a ResNet-tiny and LSTM 2x256, trained to the SPL terminal reward). The shipped VO adds a refining pass
(``vo.refine``), a second training stage over a first one's checkpoint: ``vo train --refine --init FIRST``
(``scripts/reproduce.py``)."""

TINY = Config(
    name="tiny",
    camera=CameraConfig(width=64, height=64),
    houses=HouseConfig(max_size_m=10.0, texture_px=64),
    vo=VOModelConfig(
        encoder="tiny", base_planes=8, input_height=64, input_width=64, fc_width=64, compression_channels=32
    ),
    vo_data=VODataConfig(pairs_per_shard=20, train_scenes=20, val_scenes=5, episodes_per_house=2),
    policy=PolicyModelConfig(encoder="tiny", base_planes=8, resize_shortest_edge=32, center_crop=None, avg_pool=1,
                             hidden_size=32, goal_embedding_dim=8, action_embedding_dim=8, rnn_hidden=32),
    policy_train=PolicyTrainConfig(num_envs=2, envs_per_worker=2, rollout_steps=16, num_mini_batches=2,
                                   train_episodes=20, bc_steps=64, dagger_steps=64, ppo_steps=64, torch_threads=1),
)
"""Seconds-long tests: 64x64 frames, small houses and a ResNet-tiny VO."""

PRESETS = {"tiny": TINY, "cpu": CPU, "paper": PAPER}


def get_preset(name: str) -> Config:
    """The named preset; raises MaplessError naming the known ones."""
    try:
        return PRESETS[name]
    except KeyError:
        raise MaplessError(f"unknown preset {name!r}; expected one of {', '.join(PRESETS)}") from None


_ANY = object()

REMOVED_FIELDS: dict[tuple[str, str], tuple[Any, str]] = {
    ("odometry", "learned_covariance"): (_ANY, "a VO's error model is now its checkpoint's 'error_model'"),
    ("vo", "compensate_forward"): (False, "forward compensation was measured, not kept, and removed"),
}
"""Config fields removed since checkpoints were written with them, each with the value a checkpoint must hold for
it to mean the same today (``_ANY``: its value lives elsewhere now) and why: ``upgrade_config_dict`` drops them, so
those checkpoints load and resume as they are, and refuses one that used the removed feature."""

MOVED_FIELDS: dict[tuple[str, str], tuple[str, str]] = {
    ("policy_train", "blind"): ("policy", "blind"),
}
"""Config fields moved to another section since checkpoints were written with them ({old: new}):
``upgrade_config_dict`` moves their value. ``blind`` was a training option, so an evaluation of a blind checkpoint
saw the depth it was trained without; it is now the network's."""

RENAMED_VALUES = {("policy", "encoder"): {"small": "tiny"}}
"""Config values renamed since mapless 0.1 (the policy's ResNet-tiny was called 'small'): ``upgrade_config_dict``
maps them, so checkpoints written before load and resume as they are."""


def upgrade_config_dict(data: dict[str, Any]) -> dict[str, Any]:
    """``data`` (a ``Config.to_dict()`` read from a file) with ``RENAMED_VALUES`` mapped to today's,
    ``MOVED_FIELDS`` moved and ``REMOVED_FIELDS`` dropped, in place."""
    for (section, name), (to_section, to_name) in MOVED_FIELDS.items():
        part = data.get(section)
        if isinstance(part, dict) and name in part:
            value = part.pop(name)
            target = data.setdefault(to_section, {})
            if isinstance(target, dict):
                if to_name in target and target[to_name] != value:
                    raise ValueError(f"{section}.{name}={value!r} and {to_section}.{to_name}={target[to_name]!r}: "
                                     f"the one setting is recorded twice, differently")
                target[to_name] = value
    for (section, name), (required, why) in REMOVED_FIELDS.items():
        part = data.get(section)
        if isinstance(part, dict) and name in part:
            value = part.pop(name)
            if required is not _ANY and value != required:
                raise ValueError(f"{section}.{name}={value!r}: {why}; this mapless cannot run it (an earlier version "
                                 "can)")
    for (section, name), renames in RENAMED_VALUES.items():
        part = data.get(section)
        if isinstance(part, dict) and isinstance(part.get(name), str) and part[name] in renames:
            part[name] = renames[part[name]]
    return data


def config_from_dict(data: dict[str, Any], cls: type = Config, *, source: str = "config") -> Any:
    """Rebuild a (nested) config dataclass from ``to_dict`` output, e.g. one stored in a checkpoint or JSON.

    Missing keys take the dataclass defaults (a config written before a field existed); a key the dataclass does
    not have raises ValueError naming the dotted key and ``source`` (the file it came from), since silently
    dropping it would run another configuration than the one recorded."""
    return _from_dict(data, cls, source, "")


def _from_dict(data: dict[str, Any], cls: type, source: str, prefix: str) -> Any:
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"{source}: unknown config key {prefix}{unknown[0]!r}"
                         f"{f' (and {len(unknown) - 1} more)' if len(unknown) > 1 else ''}; "
                         f"{cls.__name__} has {', '.join(sorted(names))}")
    defaults = cls()
    kwargs = {}
    for f in fields(cls):
        if f.name not in data:
            continue
        value = data[f.name]
        current = getattr(defaults, f.name)
        if is_dataclass(current) and isinstance(value, dict):
            value = _from_dict(value, type(current), source, f"{prefix}{f.name}.")
        elif isinstance(value, list):
            value = _to_tuple(value)
        kwargs[f.name] = value
    return cls(**kwargs)


def _to_tuple(value: Any) -> Any:
    if isinstance(value, list):
        return tuple(_to_tuple(v) for v in value)
    return value
