"""The renderer's passes for a look other than ``plain`` (:mod:`parksim.render.gl` calls them):

* the ego lit by a coloured sun and sky (:data:`VS_EGO_COLOR`, in its vertex shader as ever; the
  renderer's white-light :data:`VS_EGO` shares its inputs and encoding);
* :meth:`LookPasses.ground`, per view, multiplies the ground's colour by the look's textures
  (:class:`parksim.render.looks.GroundDetail`): one quad on z = 0 drawn like the ego's shadow
  (:func:`multiply_pass`), over every ground decal, hidden by whatever stands on the ground, colour only;
* :meth:`LookPasses.camera`, on the read-back colour of all views (:class:`CameraEffects`, on
  the CPU: a full-screen pass costs llvmpipe some 25 ms): slight blur, exposure and vignetting,
  sensor noise (chosen by a frame seed, a hash of the pose and the look's seed, so the same pose
  gives the same frame). RGB only: the class and the depth are untouched.

The ground's texture holds the look's grain too, sampled without filtering (filtering, or a second
tiled grain texture, tripled the pass's cost on llvmpipe).
"""

from __future__ import annotations

import zlib
from contextlib import contextmanager

import cv2
import numpy as np

# the ego's vertex shaders: the same inputs, sRGB encoding and emissive rule, lit by white or by coloured light
_EGO_UNIFORMS = """
#version 330
uniform mat4 mvp;
uniform vec3 sun_dir;  // towards the sun, in base_link
uniform vec3 light;    // sun, sky and ground irradiance (linear)
"""
_EGO_MAIN = """in vec3 in_pos;
in vec3 in_nrm;
in vec4 in_alb;        // linear albedo, emissive flag in alpha
in float in_cls;
flat out vec4 v_col;
vec3 srgb(vec3 c) {
    c = clamp(c, 0.0, 1.0);
    return mix(12.92 * c, 1.055 * pow(c, vec3(1.0 / 2.4)) - 0.055, step(0.0031308, c));
}
void main() {
    gl_Position = mvp * vec4(in_pos, 1.0);
%s
    v_col = vec4(srgb(in_alb.a > 0.5 ? in_alb.rgb : in_alb.rgb * k), in_cls / 255.0);
}
"""
VS_EGO = _EGO_UNIFORMS + _EGO_MAIN % (
    "    float k = light.y * (0.5 + 0.5 * in_nrm.z) + light.z * (0.5 - 0.5 * in_nrm.z)"
    " + light.x * max(dot(in_nrm, sun_dir), 0.0);")
VS_EGO_COLOR = _EGO_UNIFORMS + """uniform vec3 sun_col;
uniform vec3 sky_col;
uniform vec3 bounce_col;
""" + _EGO_MAIN % """    vec3 k = light.y * (0.5 + 0.5 * in_nrm.z) * sky_col + light.z * (0.5 - 0.5 * in_nrm.z) * bounce_col
             + light.x * max(dot(in_nrm, sun_dir), 0.0) * sun_col;"""
_VS_GROUND = """
#version 330
uniform mat4 mvp;
in vec3 in_pos;
out vec2 v_xy;
void main() { gl_Position = mvp * vec4(in_pos, 1.0); v_xy = in_pos.xy; }
"""
_FS_GROUND = """
#version 330
uniform sampler2D lot;
uniform vec4 lot_map;    // origin x, y [m]; 1 / the texture's width, height [1/m]
in vec2 v_xy;
layout(location = 0) out vec4 f_col;
void main() { f_col = vec4(texture(lot, (v_xy - lot_map.xy) * lot_map.zw).rgb, 1.0); }
"""
_RGB_ONLY = [(True, True, True, False), (False, False, False, False)]
_ALL = [(True,) * 4] * 2
GROUND_OFFSET = (-3.0, -12.0)  # the ego's shadow and the look's ground: over every ground decal


@contextmanager
def multiply_pass(ctx, fbo):
    """What is drawn inside multiplies the colour in ``fbo`` (the ego's shadow in :mod:`parksim.render.gl`, the
    look's ground here): over every ground decal (:data:`GROUND_OFFSET`), hidden by whatever stands on the
    ground (depth test ``<=``, no depth writes), colour only (the class in alpha and the z attachment kept)."""
    import moderngl as mgl

    ctx.polygon_offset = GROUND_OFFSET
    ctx.depth_func = "<="
    ctx.enable(mgl.BLEND)
    ctx.blend_func = (mgl.DST_COLOR, mgl.ZERO)
    fbo.depth_mask = False
    fbo.color_mask = _RGB_ONLY
    yield
    fbo.color_mask = _ALL
    fbo.depth_mask = True
    ctx.disable(mgl.BLEND)
    ctx.depth_func = "<"
    ctx.polygon_offset = (0.0, 0.0)


def set_ego_light(prog, light) -> None:
    """Set the coloured-light uniforms of a :data:`VS_EGO_COLOR` program."""
    prog["sun_col"].value = tuple(float(v) for v in light.sun_color)
    prog["sky_col"].value = tuple(float(v) for v in light.sky_color)
    prog["bounce_col"].value = tuple(float(v) for v in light.bounce_color)


def frame_seed(pose, look_seed: int) -> int:
    """The sensor noise's seed for a frame at ``pose``: the same pose, the same noise."""
    return zlib.crc32(np.asarray(pose, np.float64).tobytes(), look_seed & 0xFFFFFFFF)


class LookPasses:
    """GL objects of a look's ground and camera passes in ``renderer``'s context (a
    :class:`parksim.render.gl.Renderer`); ``keep`` registers each for release."""

    def __init__(self, renderer, keep):
        import moderngl

        self._mgl = moderngl
        self.r = renderer
        ctx, mesh = renderer.ctx, renderer.mesh
        self.look = mesh.look
        self.ground_vao = None
        d = mesh.ground_detail
        if d is not None:
            prog = keep(ctx.program(vertex_shader=_VS_GROUND, fragment_shader=_FS_GROUND))
            H, W = d.lot.shape[:2]
            lot = np.concatenate([d.lot, np.full((H, W, 1), 255, np.uint8)], axis=2)  # RGBA: llvmpipe's fast path
            self.lot = keep(ctx.texture((W, H), 4, lot.tobytes()))
            self.lot.repeat_x = self.lot.repeat_y = False
            self.lot.filter = (moderngl.NEAREST, moderngl.NEAREST)  # a third of linear filtering's cost
            prog["lot"].value = 0
            prog["lot_map"].value = (d.origin[0], d.origin[1], 1.0 / (W * d.texel), 1.0 / (H * d.texel))
            x0, y0, x1, y1 = mesh.ground_extent
            quad = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y0, 0], [x1, y1, 0], [x0, y1, 0]], "f4")
            buf = keep(ctx.buffer(quad.tobytes()))
            self.ground_prog = prog
            self.ground_vao = keep(ctx.vertex_array(prog, [(buf, "3f", "in_pos")]))
        self.effects = CameraEffects(self.look, renderer.H, renderer.W, len(renderer.rig)) \
            if self.look.has_camera_effects else None

    def ground(self, mvp: bytes) -> None:
        """Multiply the ground of the current viewport by the look's textures."""
        if self.ground_vao is None:
            return
        with multiply_pass(self.r.ctx, self.r.fbo):
            self.lot.use(0)
            self.ground_prog["mvp"].write(mvp)
            self.ground_vao.render(self._mgl.TRIANGLES)

    def camera(self, pose, rgb: np.ndarray) -> None:
        """Apply the look's camera effects in place to ``rgb`` (V * H, W, 3 or 4) read back at ``pose``."""
        if self.effects is not None:
            self.effects.apply(rgb, frame_seed(pose, self.look.seed))


class CameraEffects:
    """A look's camera effects on the CPU (OpenCV, about 1 ms for four views): slight blur (a
    Gaussian, each view on its own), then exposure and vignetting (one gain map), then sensor noise
    (one of :data:`NOISE_FRAMES` precomputed patterns, chosen by the frame seed). On RGBA the alpha
    (the class) is kept."""

    NOISE_FRAMES = 6

    def __init__(self, look, H: int, W: int, V: int):
        self.look, self.H, self.V = look, H, V
        v, u = np.mgrid[0:H, 0:W].astype(np.float32)
        r2 = 0.5 * (((u + 0.5) / W * 2 - 1) ** 2 + ((v + 0.5) / H * 2 - 1) ** 2)  # 1 at the corners
        lin = (2.0 ** look.exposure) * (1.0 - look.vignetting * r2 * r2)
        g = np.clip(128.0 * lin ** (1 / 2.2), 0, 255).astype(np.uint8)  # on sRGB values, 128 = 1
        self.gain = {c: np.ascontiguousarray(np.tile(np.dstack([g] * 3 + [np.full_like(g, 128)] * (c - 3)), (V, 1, 1)))
                     for c in (3, 4)}
        self.noise: dict = {}

    def _noise(self, c: int) -> tuple[np.ndarray, np.ndarray]:
        """The noise patterns for ``c``-channel images, made on first use (the same for 3 and 4)."""
        if c not in self.noise:
            rng = np.random.default_rng([self.look.seed, 4])
            n = rng.normal(0.0, 255.0 * self.look.noise, (self.NOISE_FRAMES, self.V * self.H, self.gain[3].shape[1], 3))
            n = np.concatenate([np.round(n), np.zeros((*n.shape[:3], c - 3))], axis=3)
            self.noise[c] = (np.clip(n, 0, 255).astype(np.uint8), np.clip(-n, 0, 255).astype(np.uint8))
        return self.noise[c]

    def apply(self, img: np.ndarray, seed: int) -> None:
        c = img.shape[2]
        if self.look.blur > 0:
            alpha = cv2.extractChannel(img, 3) if c == 4 else None
            for i in range(self.V):
                view = img[i * self.H:(i + 1) * self.H]
                cv2.GaussianBlur(view, (3, 3), self.look.blur, dst=view)
            if alpha is not None:
                cv2.insertChannel(alpha, img, 3)
        cv2.multiply(img, self.gain[c], dst=img, scale=1 / 128)
        if self.look.noise > 0:
            k = seed % self.NOISE_FRAMES
            plus, minus = self._noise(c)
            cv2.add(img, plus[k], dst=img)
            cv2.subtract(img, minus[k], dst=img)


def needs_passes(mesh) -> bool:
    """Whether ``mesh``'s look draws ground detail or camera effects."""
    return mesh.ground_detail is not None or mesh.look.has_camera_effects

