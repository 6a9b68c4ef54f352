"""Headless RGB-D rendering with moderngl on EGL (Mesa llvmpipe on CPU machines, the GPU driver elsewhere).

One GL context per process, created lazily by the first ``Renderer`` that draws (never create one before forking
workers: a forked child of a process that made a context hangs; the vector env spawns). Two passes per frame:

1. scene pass: the whole ``SceneMesh`` in one draw call into an RGBA8 colour target and an R32F target holding
   linear z-depth in metres (0 where nothing was hit), exact to float precision (RENDERER_FACTS);
   For observations the same pass applies the Gaussian RGB noise (HS GaussianNoiseModel) per fragment;
2. sensor pass (observations only): a full-screen pass applying Redwood depth noise (HS
   RedwoodDepthNoiseModel, with the table layout of ``SensorNoiseConfig``) to the clean depth, then the depth
   clip and normalization of habitat-lab; one fragment computes a 2x2 block of output pixels.

Randomness is a counter-based hash (lowbias32) of (pixel, frame seed, word index), so a frame is a pure function
of (scene, pose, seed). The three RGB normals and the disparity normal come from Box-Muller on 24-bit uniforms.
The two pixel jitters of the Redwood model only matter through ``int(j + 0.25 m r + 0.5)``, an integer offset
``floor(0.25 m r + 0.5)`` clamped to the image, so they are drawn directly from that offset's exact discrete
distribution, P(offset <= k) = Phi((k + 0.5) / (0.25 m)), by comparing a 16-bit uniform with its CDF (offsets
beyond +-4 px, probability Phi(-18 / m), are not represented). On llvmpipe the hashing and transcendental
functions cost as much as rasterizing the scene, hence these economies. ``mapless.sim.sensor_noise`` holds the
   same models in numpy, the reference these shaders are tested against.

Images come back with row 0 at the top: RGB (H, W, 3) uint8, depth (H, W) float32 (metres for ``render_clean``,
the processed observation for ``render``).
"""

from __future__ import annotations

import math
import struct

import moderngl
import numpy as np
from scipy.special import ndtr

from mapless.config import CameraConfig, SensorNoiseConfig
from mapless.devices import flat_lookup_table, load_redwood_table, redwood_lookup_stride
from mapless.errors import MaplessError
from mapless.geometry import camera_intrinsics
from mapless.scenes.mesh import SceneMesh

_CONTEXT: moderngl.Context | None = None

_SCENE_VS = """
#version 330
uniform mat4 u_view;
uniform mat4 u_proj;
in vec3 in_pos;
in vec2 in_uv;
in vec3 in_color;
in float in_layer;
out vec2 v_uv;
out vec3 v_color;
flat out float v_layer;
out float v_z;
void main() {
    vec4 p = u_view * vec4(in_pos, 1.0);
    v_z = -p.z;
    v_uv = in_uv;
    v_color = in_color;
    v_layer = in_layer;
    gl_Position = u_proj * p;
}
"""

_NOISE_GLSL = """
// Counter-based randomness: every word is a fresh hash (lowbias32, two multiplies) of (pixel, frame seed, k).
uint lowbias32(uint w) {
    w ^= w >> 16u; w *= 0x7feb352du; w ^= w >> 15u; w *= 0x846ca68bu; w ^= w >> 16u;
    return w;
}

uint random_word(uint key, uint k) {
    return lowbias32(key ^ (k * 0x9e3779b9u));
}

vec2 box_muller(uint a, uint b) {
    float u1 = (float(int(a >> 8u)) + 1.0) * (1.0 / 16777216.0);  // int first: signed conversion is native
    float u2 = float(int(b >> 8u)) * (1.0 / 16777216.0);
    float r = sqrt(-2.0 * log(u1));
    return r * vec2(cos(6.283185307179586 * u2), sin(6.283185307179586 * u2));
}
"""

_SCENE_FS = """
#version 330
uniform sampler2DArray u_tex;
uniform float u_rgb_intensity;
uniform uint u_seed;
uniform int u_width;
in vec2 v_uv;
in vec3 v_color;
flat in float v_layer;
in float v_z;
layout(location = 0) out vec4 out_color;
layout(location = 1) out float out_depth;
""" + _NOISE_GLSL + """
void main() {
    vec3 c = v_color;
    if (v_layer >= 0.0) c *= texture(u_tex, vec3(v_uv, v_layer)).rgb;
    if (u_rgb_intensity > 0.0) {
        // GaussianNoiseModel: clip(rgb / 255 + intensity * N(0, 1), 0, 1) * 255, truncated to uint8. Computed per
        // fragment from (pixel, seed) only, so the visible fragment's noise does not depend on draw order.
        ivec2 px = ivec2(gl_FragCoord.xy);
        uint key = lowbias32(uint(px.y * u_width + px.x) ^ lowbias32(u_seed));
        vec2 n01 = box_muller(random_word(key, 1u), random_word(key, 2u));
        vec2 n2 = box_muller(random_word(key, 3u), random_word(key, 4u));
        c = floor(clamp(floor(c * 255.0 + 0.5) * (1.0 / 255.0) + u_rgb_intensity * vec3(n01, n2.x), 0.0, 1.0)
                  * 255.0 + 1e-3) * (1.0 / 255.0);
    }
    out_color = vec4(c, 1.0);
    out_depth = v_z;
}
"""

_BACKGROUND_VS = """
#version 330
in vec2 in_xy;
out vec2 v_uv;
out vec3 v_color;
flat out float v_layer;
out float v_z;
void main() {
    v_uv = vec2(0.0);
    v_color = vec3(0.0);
    v_layer = -1.0;
    v_z = 0.0;
    gl_Position = vec4(in_xy, 1.0, 1.0);  // on the far plane: only pixels no geometry covered pass the depth test
}
"""

_QUAD_VS = """
#version 330
in vec2 in_xy;
void main() { gl_Position = vec4(in_xy, 0.0, 1.0); }
"""

_SENSOR_FS = """
#version 430
uniform sampler2D u_depth;
layout(std430, binding = 0) readonly buffer RedwoodTable { float u_table[]; };
uniform uint u_seed;
uniform vec4 u_jitter_cdf_lo;
uniform vec4 u_jitter_cdf_hi;
uniform float u_redwood_mult;
uniform int u_redwood_on;
uniform int u_stride;
uniform ivec2 u_size;
uniform float u_col_scale;
uniform float u_row_scale;
uniform float u_min_depth;
uniform float u_max_depth;
uniform int u_normalize;
layout(location = 0) out vec4 out_depth4;
""" + _NOISE_GLSL + """
int jitter(uint bits16) {
    // Offset floor(0.25 m r + 0.5), r ~ N(0, 1), from its exact CDF; the 16-bit uniform is centred in its bin
    // so it never equals 0 or 1 (which would select the extreme offsets with probability 2^-16).
    vec4 u = vec4((float(int(bits16)) + 0.5) * (1.0 / 65536.0));
    return int(dot(step(u_jitter_cdf_lo, u) + step(u_jitter_cdf_hi, u), vec4(1.0))) - 4;
}

float redwood(ivec2 px, uint jitter_bits, float r2) {
    int y = clamp(px.y + jitter(jitter_bits & 0xffffu), 0, u_size.y - 1);
    int x = clamp(px.x + jitter(jitter_bits >> 16u), 0, u_size.x - 1);
    float d = texelFetch(u_depth, ivec2(x & ~1, y & ~1), 0).r;  // 2x2 downsample
    // Cell of the 640x480 model grid: X = int(x / (W - 1) * 639 + 0.5), xb = X / 8, yb = Y / 6; the scales are
    // uniforms (exact: the products never come within 1/1278 of a rounding boundary for W, H <= 640).
    int xb = int(float(x) * u_col_scale + 0.5) >> 3;
    int yb = (int(float(y) * u_row_scale + 0.5) * 43691) >> 18;  // Y / 6, exact for 0 <= Y < 100000
    int i2 = int((d + 1.0) * 0.5);
    float a = (d - float(2 * i2 - 1)) * 0.5;
    int cell = yb * 400 + xb * u_stride;
    float f = (1.0 - a) * u_table[cell + max(i2 - 1, 0)] + a * u_table[cell + min(i2, 4)];
    // denom = round((35.130 / ud + 0.027778 m r2) * 8) with ud = d / f.
    float denom = roundEven(281.04 * f / d + 0.222224 * u_redwood_mult * r2);
    bool valid = d < 10.0 && d > 0.0 && f >= 1e-5 && denom > 1e-5;
    return valid ? 281.04 / denom : 0.0;
}

void main() {
    // One fragment per 2x2 pixel block (the Redwood model's own downsampling grid): the block's four outputs
    // (x0y0, x1y0, x0y1, x1y1) go to the four channels, sharing one Box-Muller pair per two pixels and the
    // per-fragment overhead of llvmpipe (half the cost of one fragment per pixel).
    ivec2 p0 = ivec2(gl_FragCoord.xy) * 2;
    vec4 d;
    if (u_redwood_on == 1) {
        uint key = lowbias32(uint(p0.y * u_size.x + p0.x) ^ lowbias32(u_seed ^ 0x5bd1e995u));
        vec2 na = box_muller(random_word(key, 5u), random_word(key, 6u));
        vec2 nb = box_muller(random_word(key, 7u), random_word(key, 8u));
        d = vec4(redwood(p0, random_word(key, 1u), na.x), redwood(p0 + ivec2(1, 0), random_word(key, 2u), na.y),
                 redwood(p0 + ivec2(0, 1), random_word(key, 3u), nb.x),
                 redwood(p0 + ivec2(1, 1), random_word(key, 4u), nb.y));
    } else {
        ivec2 hi = u_size - 1;
        d = vec4(texelFetch(u_depth, min(p0, hi), 0).r, texelFetch(u_depth, min(p0 + ivec2(1, 0), hi), 0).r,
                 texelFetch(u_depth, min(p0 + ivec2(0, 1), hi), 0).r, texelFetch(u_depth, min(p0 + 1, hi), 0).r);
    }
    d = clamp(d, u_min_depth, u_max_depth);
    if (u_normalize == 1) d = (d - u_min_depth) / (u_max_depth - u_min_depth);
    out_depth4 = d;
}
"""


class RendererError(MaplessError):
    """No headless OpenGL context could be created (missing EGL / Mesa libraries)."""


def has_gl_context() -> bool:
    """Whether this process has created its GL context (a process that has must not fork workers that render)."""
    return _CONTEXT is not None


def gl_context() -> moderngl.Context:
    """This process's headless EGL context (created on first use)."""
    global _CONTEXT
    if _CONTEXT is None:
        try:
            _CONTEXT = moderngl.create_standalone_context(backend="egl")
        except Exception as err:  # moderngl raises bare Exception when EGL/Mesa is missing
            raise RendererError(
                f"cannot create a headless EGL OpenGL context ({err}); install libegl1 libegl-mesa0 libgl1 "
                "libgl1-mesa-dri (scripts/install.sh does)"
            ) from err
    return _CONTEXT


def jitter_cdf(multiplier: float) -> np.ndarray:
    """(8,) float32 P(offset <= k), k = -4..3, of the Redwood pixel jitter offset floor(0.25 m r + 0.5), r ~ N(0, 1)
    (all mass at 0 when m = 0)."""
    k = np.arange(-4, 4, dtype=np.float64)
    if multiplier == 0:
        return (k >= 0).astype(np.float32)
    return ndtr((k + 0.5) / (0.25 * multiplier)).astype(np.float32)


def projection_matrix(camera: CameraConfig) -> np.ndarray:
    """4x4 GL projection of the camera's pinhole, with the image y axis flipped so row 0 comes back on top."""
    fx, fy, _, _ = camera_intrinsics(camera.width, camera.height, camera.hfov_deg)
    n, f = camera.near_m, camera.far_m
    p = np.zeros((4, 4))
    p[0, 0] = 2.0 * fx / camera.width
    p[1, 1] = -2.0 * fy / camera.height  # flip: GL rows are bottom-up
    p[2, 2] = -(f + n) / (f - n)
    p[2, 3] = -2.0 * f * n / (f - n)
    p[3, 2] = -1.0
    return p


class Renderer:
    """Renders one scene at a time from camera poses; the camera rig and sensor models come from config."""

    def __init__(self, camera: CameraConfig, noise: SensorNoiseConfig | None = None) -> None:
        self.camera = camera
        self.noise = noise if noise is not None else SensorNoiseConfig(rgb_intensity=0.0, redwood_enabled=False)
        self.ctx = gl_context()
        ctx = self.ctx
        w, h = camera.width, camera.height
        self._scene_prog = ctx.program(vertex_shader=_SCENE_VS, fragment_shader=_SCENE_FS)
        self._background_prog = ctx.program(vertex_shader=_BACKGROUND_VS, fragment_shader=_SCENE_FS)
        self._sensor_prog = ctx.program(vertex_shader=_QUAD_VS, fragment_shader=_SENSOR_FS)
        self._color = ctx.texture((w, h), 4)
        self._depth = ctx.texture((w, h), 1, dtype="f4")
        for tex in (self._color, self._depth):
            tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self._zbuf = ctx.depth_renderbuffer((w, h))
        self._scene_fbo = ctx.framebuffer([self._color, self._depth], self._zbuf)
        self._blocks = ((h + 1) // 2, (w + 1) // 2)
        self._out_depth = ctx.renderbuffer((self._blocks[1], self._blocks[0]), 4, dtype="f4")
        self._sensor_fbo = ctx.framebuffer([self._out_depth])
        self._depth_blocks = np.empty((*self._blocks, 4), dtype=np.float32)
        tri = np.array([-1.0, -1.0, 3.0, -1.0, -1.0, 3.0], dtype="f4")
        self._tri = ctx.buffer(tri.tobytes())
        self._quad = ctx.vertex_array(self._sensor_prog, [(self._tri, "2f", "in_xy")])
        self._background = ctx.vertex_array(self._background_prog, [(self._tri, "2f", "in_xy")])
        table = flat_lookup_table(load_redwood_table(self.noise.redwood_table_path), self.noise.redwood_table_layout)
        self._table = ctx.buffer(np.ascontiguousarray(table, dtype="f4").tobytes())  # storage buffer: cheaper
        sp = self._sensor_prog                                                        # than a texture on llvmpipe
        sp["u_depth"].value = 1
        cdf = jitter_cdf(self.noise.redwood_multiplier)
        sp["u_jitter_cdf_lo"].value, sp["u_jitter_cdf_hi"].value = tuple(cdf[:4]), tuple(cdf[4:])
        sp["u_redwood_mult"].value = float(self.noise.redwood_multiplier)
        sp["u_redwood_on"].value = int(self.noise.redwood_enabled)
        sp["u_stride"].value = redwood_lookup_stride(self.noise.redwood_table_layout)
        sp["u_size"].value = (w, h)
        sp["u_col_scale"].value = 639.0 / (w - 1)
        sp["u_row_scale"].value = 479.0 / (h - 1)
        sp["u_min_depth"].value = float(camera.min_depth_m)
        sp["u_max_depth"].value = float(camera.max_depth_m)
        sp["u_normalize"].value = int(camera.normalize_depth)
        self._u_seed = sp["u_seed"]
        for prog in (self._scene_prog, self._background_prog):
            prog["u_width"].value = w
            prog["u_rgb_intensity"].value = float(self.noise.rgb_intensity)
        self._u_scene_seed = self._scene_prog["u_seed"]
        self._u_background_seed = self._background_prog["u_seed"]
        self._u_rgb_intensity = self._scene_prog["u_rgb_intensity"]
        self._scene_prog["u_proj"].write(projection_matrix(camera).T.astype("f4").tobytes())
        self._u_view = self._scene_prog["u_view"]
        pitch = math.radians(camera.pitch_deg)
        self._pitch_cos_sin = (math.cos(pitch), math.sin(pitch))
        self._vao: moderngl.VertexArray | None = None
        self._textures: moderngl.TextureArray | None = None
        self._buffers: list[moderngl.Buffer] = []
        self._rgb = np.empty((h, w, 3), dtype=np.uint8)
        self._depth_out = np.empty((h, w), dtype=np.float32)
        self.triangles = 0

    def set_scene(self, mesh: SceneMesh) -> None:
        """Upload a scene (replacing the previous one)."""
        self._release_scene()
        ctx = self.ctx
        vbo = np.concatenate(
            [mesh.vertices, mesh.uvs, mesh.colors, mesh.layers[:, None]], axis=1
        ).astype("f4")
        buf = ctx.buffer(vbo.tobytes())
        ibo = ctx.buffer(mesh.faces.astype("u4").tobytes())
        self._buffers = [buf, ibo]
        self._vao = ctx.vertex_array(
            self._scene_prog, [(buf, "3f 2f 3f 1f", "in_pos", "in_uv", "in_color", "in_layer")], ibo,
            index_element_size=4,
        )
        textures = mesh.textures if len(mesh.textures) else np.full((1, 1, 1, 3), 255, dtype=np.uint8)
        layers, size = textures.shape[0], textures.shape[1]
        self._textures = ctx.texture_array((size, size, layers), 3, np.ascontiguousarray(textures).tobytes())
        self._textures.build_mipmaps()
        self._textures.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
        self._textures.repeat_x = self._textures.repeat_y = True
        self.triangles = len(mesh.faces)

    def _release_scene(self) -> None:
        for obj in [self._vao, self._textures, *self._buffers]:
            if obj is not None:
                obj.release()
        self._vao, self._textures, self._buffers = None, None, []

    def _view_bytes(self, pose: np.ndarray) -> bytes:
        """Column-major float32 view matrix (camera-from-world) of the camera on an agent at ``pose``: the
        inverse of ``geometry.camera_to_world``, written out (this runs every frame)."""
        cy, sy = math.cos(pose[3]), math.sin(pose[3])
        cp, sp = self._pitch_cos_sin
        # World-from-camera rotation R = Ry(yaw) Rx(pitch); the view matrix is [R^T | -R^T t].
        r = ((cy, sy * sp, sy * cp), (0.0, cp, -sp), (-sy, cy * sp, cy * cp))
        t = (float(pose[0]), float(pose[1]) + self.camera.mount_height_m, float(pose[2]))
        tx = [-(r[0][i] * t[0] + r[1][i] * t[1] + r[2][i] * t[2]) for i in range(3)]
        return struct.pack(
            "16f", r[0][0], r[0][1], r[0][2], 0.0, r[1][0], r[1][1], r[1][2], 0.0, r[2][0], r[2][1], r[2][2], 0.0,
            tx[0], tx[1], tx[2], 1.0,
        )

    def _draw_scene(self, pose: np.ndarray, seed: int | None) -> None:
        """Scene pass; with a seed the RGB noise is applied (per fragment), without it the colour is clean."""
        if self._vao is None:
            raise RuntimeError("Renderer.set_scene must be called before rendering")
        if seed is None:
            self._u_rgb_intensity.value = 0.0
        else:
            self._u_rgb_intensity.value = float(self.noise.rgb_intensity)
            self._u_scene_seed.value = seed & 0xFFFFFFFF
        self._u_view.write(self._view_bytes(pose))
        ctx = self.ctx
        self._scene_fbo.use()
        ctx.enable_only(moderngl.DEPTH_TEST)
        self._scene_fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        self._textures.use(0)
        self._vao.render(moderngl.TRIANGLES)
        if seed is not None and self.noise.rgb_intensity > 0:
            # Pixels that hit nothing get sensor noise too (HS adds it to the whole frame).
            self._u_background_seed.value = seed
            ctx.depth_func = "<="
            self._background.render(moderngl.TRIANGLES)
            ctx.depth_func = "<"

    def render_clean(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Noise-free RGB (H, W, 3) uint8 and metric z-depth (H, W) float32 (0 = no geometry) at agent ``pose``."""
        self._draw_scene(pose, None)
        self._scene_fbo.read_into(self._rgb, components=3, attachment=0)
        self._scene_fbo.read_into(self._depth_out, components=1, attachment=1, dtype="f4")
        return self._rgb.copy(), self._depth_out.copy()

    def render(self, pose: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """Observation RGB (H, W, 3) uint8 and depth (H, W) float32 with the sensor models applied (frame noise
        determined by ``seed``), clipped to the depth range and normalized if the camera says so."""
        seed = int(seed) & 0xFFFFFFFF
        self._draw_scene(pose, seed)
        self._sensor_fbo.use()
        self.ctx.disable(moderngl.DEPTH_TEST)
        self._depth.use(1)
        self._table.bind_to_storage_buffer(0)
        self._u_seed.value = seed
        self._quad.render(moderngl.TRIANGLES)
        self._scene_fbo.read_into(self._rgb, components=3, attachment=0)
        self._sensor_fbo.read_into(self._depth_blocks, components=4, attachment=0, dtype="f4")
        hb, wb = self._blocks
        blocks = self._depth_blocks.reshape(hb, wb, 2, 2).transpose(0, 2, 1, 3).reshape(2 * hb, 2 * wb)
        self._depth_out[...] = blocks[: self.camera.height, : self.camera.width]
        return self._rgb.copy(), self._depth_out.copy()

    def release(self) -> None:
        """Free this renderer's GL objects (the context stays for the process)."""
        self._release_scene()
        for obj in (self._scene_fbo, self._sensor_fbo, self._color, self._depth, self._zbuf, self._out_depth,
                    self._table, self._quad, self._background, self._tri, self._scene_prog, self._background_prog,
                    self._sensor_prog):
            obj.release()
