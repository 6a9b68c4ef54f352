"""The scene mesh every stage shares: an indexed triangle mesh with per-vertex texture coordinates, tint and
texture layer, in the world frame of ``mapless.geometry`` (metres, y up)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class SceneMesh:
    """Indexed triangles ready to render (one draw call) and to slice into a navigation grid.

    The colour of a fragment is ``colors[v] * textures[layers[v]](uvs[v])``; a vertex with layer -1 is untextured
    (colour only). Texture coordinates repeat (GL_REPEAT).
    """

    vertices: np.ndarray
    """(N, 3) float32 positions, metres, y up."""
    faces: np.ndarray
    """(F, 3) uint32 vertex indices; counter-clockwise seen from the visible side."""
    uvs: np.ndarray
    """(N, 2) float32 texture coordinates."""
    colors: np.ndarray
    """(N, 3) float32 linear RGB tint in [0, 1] (vertex colour, or baked shading times material colour)."""
    layers: np.ndarray
    """(N,) float32 texture layer index into ``textures``, -1 for untextured vertices."""
    textures: np.ndarray
    """(L, S, S, 3) uint8 texture array, L >= 0 square layers of one size S."""

    def __post_init__(self) -> None:
        n = len(self.vertices)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise ValueError(f"vertices must be (N, 3), got {self.vertices.shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3:
            raise ValueError(f"faces must be (F, 3), got {self.faces.shape}")
        if len(self.faces) and (self.faces.min() < 0 or self.faces.max() >= n):
            raise ValueError("faces index outside the vertex array")
        if self.uvs.shape != (n, 2) or self.colors.shape != (n, 3) or self.layers.shape != (n,):
            raise ValueError("uvs, colors and layers must have one row per vertex")
        if self.textures.ndim != 4 or self.textures.shape[-1] != 3 or self.textures.dtype != np.uint8:
            raise ValueError(f"textures must be (L, S, S, 3) uint8, got {self.textures.shape} {self.textures.dtype}")
        if len(self.layers) and self.layers.max() >= len(self.textures):
            raise ValueError("a vertex uses a texture layer that does not exist")

    @property
    def triangles(self) -> np.ndarray:
        """(F, 3, 3) float64 corner positions of every face."""
        return self.vertices[self.faces].astype(np.float64)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) min and max corner of the vertices."""
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])
