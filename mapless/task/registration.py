"""The Gymnasium entry point of ``mapless/PointNav-v2``: a ``PointNavEnv`` from a preset name and an episode source.

``import mapless`` registers the id with Gymnasium (``mapless/__init__.py``), pointing at ``make_pointnav_env``
here, so this module (and the renderer behind it) is imported only by the first ``gymnasium.make``::

    import gymnasium
    import mapless  # registers mapless/PointNav-v2

    env = gymnasium.make("mapless/PointNav-v2", preset="tiny", split="val", episodes=5)
    obs, info = env.reset(seed=0)

The keyword arguments mirror the ``mapless eval`` flags (``--preset --split --family --episodes --episodes-file
--scenes-dir --allow-outside-scenes-dir --episode-seed``). The environment ends episodes itself (STOP, or
truncation after the task's ``max_episode_steps``), so the registration adds no ``TimeLimit``.
"""

from __future__ import annotations

from pathlib import Path

from mapless.config import PRESETS, Config, get_preset
from mapless.names import FAMILIES, SPLITS
from mapless.errors import MaplessError
from mapless.scenes.procedural import unknown_family
from mapless.task.env import PointNavEnv
from mapless.task.episodes import generate_split_episodes, load_episodes

ENV_ID = "mapless/PointNav-v2"


def make_pointnav_env(
    *,
    preset: str | Config = "cpu",
    split: str = "test",
    episodes: int | None = None,
    family: str = "apartment",
    episodes_file: str | Path | None = None,
    scenes_dir: str | Path | None = None,
    allow_outside_scenes_dir: bool = False,
    episode_seed: int = 0,
    sensors: bool = True,
    render_mode: str | None = None,
) -> PointNavEnv:
    """A ``PointNavEnv`` for ``gymnasium.make(ENV_ID, **kwargs)``.

    ``preset``: 'tiny', 'cpu' (default; the shipped checkpoints' size) or 'paper', or a ``Config``.
    Episodes: the first ``episodes`` (default 10) generated over the procedural houses of ``split`` and ``family``
    with ``episode_seed``; or, with ``episodes_file``, a Habitat PointNav ``.json.gz`` (all its episodes, or the
    first ``episodes``, reading only as far as those) whose mesh scene ids resolve under ``scenes_dir`` (ids that
    are absolute or climb out of it with '..' need ``allow_outside_scenes_dir=True``). ``sensors=False`` skips
    rendering.
    Raises ``MaplessError`` naming the env id and the bad argument.
    """
    if isinstance(preset, Config):
        config = preset
    elif isinstance(preset, str):
        try:
            config = get_preset(preset)
        except MaplessError as err:
            raise MaplessError(f"{ENV_ID}: {err}") from None
    else:
        raise MaplessError(f"{ENV_ID}: preset must be one of {', '.join(PRESETS)} or a Config, "
                           f"got {type(preset).__name__}")
    if episodes is not None and (isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1):
        raise MaplessError(f"{ENV_ID}: episodes must be a positive integer, got {episodes!r}")
    if episodes_file is not None:
        chosen = load_episodes(episodes_file, limit=episodes, allow_outside_scenes_dir=allow_outside_scenes_dir)
        source = str(episodes_file)
    else:
        if split not in SPLITS:
            raise MaplessError(f"{ENV_ID}: unknown split {split!r}; expected one of {', '.join(SPLITS)}")
        if family not in FAMILIES:
            raise MaplessError(f"{ENV_ID}: {unknown_family(family)}")
        chosen = generate_split_episodes(split, 10 if episodes is None else episodes, config, family=family,
                                         seed=episode_seed)
        source = f"procedural {family} {split}"
    if render_mode not in (None, *PointNavEnv.metadata["render_modes"]):
        raise MaplessError(f"{ENV_ID}: render_mode {render_mode!r}; expected None or "
                           f"{', '.join(PointNavEnv.metadata['render_modes'])}")
    return PointNavEnv(config, chosen, scenes_dir=scenes_dir, sensors=sensors, render_mode=render_mode,
                       source=source)
