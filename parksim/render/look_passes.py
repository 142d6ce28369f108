"""The renderer's passes for a look other than ``plain`` (:mod:`parksim.render.gl` calls them):

* the ego lit by a coloured sun and sky (:data:`VS_EGO_COLOR`, in its vertex shader as ever; the
  renderer's white-light :data:`VS_EGO` shares its inputs and encoding);
* :class:`GroundTexture`, on the read-back RGBA of all views, multiplies the ground's colour by the
  look's textures (:class:`parksim.render.looks.GroundDetail`): the pixels whose class is ground,
  painted line or target slot (the plane z = 0 where nothing stands on it) take the texel that their
  ray meets on the plane, the lot texture warped into each view by the plane's homography (nearest
  texel). Colour only: the class and the depth are untouched;
* :class:`CameraEffects`, on the read-back colour of all views: slight blur, exposure and
  vignetting, sensor noise (chosen by a frame seed, a hash of the pose and the look's seed, so the
  same pose gives the same frame). RGB only: the class and the depth are untouched.

Both run on the CPU with OpenCV, which is cheaper than a GL pass under llvmpipe: a pass costs it
about as much per pixel as drawing the scene did (a GL pass multiplying the texture over the ground
costs some 1.5-2 ms a frame, the texture on the CPU about 1 ms, half of it the warp; a full-screen pass
some 25 ms).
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
    """A look's ground texture and camera effects for ``renderer`` (a :class:`parksim.render.gl.Renderer`),
    both applied to the read-back on the CPU."""

    def __init__(self, renderer):
        self.look = renderer.mesh.look
        d = renderer.mesh.ground_detail
        self.texture = GroundTexture(d, renderer.rig) if d is not None else None
        self.effects = CameraEffects(self.look, renderer.H, renderer.W, len(renderer.rig)) \
            if self.look.has_camera_effects else None

    def ground(self, Ms, rgba: np.ndarray, cls: np.ndarray | None = None) -> None:
        """Multiply the ground of ``rgba`` (V * H, W, 4, read back with the views' map -> optical
        transforms ``Ms``; ``cls``: its alpha, the class, if already extracted) by the look's textures, in place."""
        if self.texture is not None:
            self.texture.apply(Ms, rgba, cls)

    def camera(self, pose, rgb: np.ndarray) -> None:
        """Apply the look's camera effects in place to ``rgb`` (V * H, W, 3 or 4) read back at ``pose``."""
        if self.effects is not None:
            self.effects.apply(rgb, frame_seed(pose, self.look.seed))


class GroundTexture:
    """The look's lot texture (:class:`parksim.render.looks.GroundDetail`) on the ground pixels of
    read-back RGBA views of ``rig``. Per view and frame the texture is warped into the image by the
    homography texel -> pixel of the plane z = 0 (nearest texel, 255 = unchanged outside the lot
    texture), only over the rows that can see the ground (below the horizon, fixed per camera on flat
    ground), and multiplied onto the pixels of the ground classes."""

    def __init__(self, detail, rig):
        H, W = detail.lot.shape[:2]
        self.lot = np.concatenate([detail.lot, np.full((H, W, 1), 255, np.uint8)], axis=2)  # RGBA: OpenCV's fast path
        t, (ox, oy) = detail.texel, detail.origin
        # texel (s, t) (OpenCV's coordinates, integers at texel centres) -> map (x, y, 1) on z = 0
        self._A = np.array([[t, 0.0, ox + 0.5 * t], [0.0, t, oy + 0.5 * t], [0.0, 0.0, 1.0]])
        self.K = [np.asarray(c.K, float) for c in rig]
        self.H, self.W = rig.size[1], rig.size[0]
        self.rows = [_ground_rows(c) for c in rig]  # per view: first row that may see the ground
        self._warp = np.empty((len(rig) * self.H, self.W, 4), np.uint8)
        self._prod = np.empty_like(self._warp)
        self._ground = np.empty((len(rig) * self.H, self.W), np.uint8)

    def apply(self, Ms, rgba: np.ndarray, cls: np.ndarray | None = None) -> None:
        """Multiply the ground pixels of ``rgba`` (V * H, W, 4; its alpha the class, or ``cls``
        (V * H, W) when given) by the texture, in place."""
        from parksim.render.soup import GROUND, LINE, TARGET_SLOT

        H, W = self.H, self.W
        cls = cv2.extractChannel(rgba, 3) if cls is None else cls
        g = cv2.inRange(cls, min(GROUND, LINE), max(GROUND, LINE), dst=self._ground)
        cv2.bitwise_or(g, cv2.compare(cls, TARGET_SLOT, cv2.CMP_EQ), dst=g)
        for i, M in enumerate(Ms):
            r0 = self.rows[i]
            if r0 >= H:
                continue
            rows = slice(i * H + r0, (i + 1) * H)
            G = np.asarray(M, float)[:3][:, [0, 1, 3]]  # map (x, y, 1) on z = 0 -> optical
            shift = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, -r0], [0.0, 0.0, 1.0]])  # rows from r0
            Hm = shift @ self.K[i] @ G @ self._A
            cv2.warpPerspective(self.lot, np.linalg.inv(Hm), (W, H - r0), dst=self._warp[rows],
                                flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT,
                                borderValue=(255, 255, 255, 255))
            cv2.multiply(rgba[rows], self._warp[rows], dst=self._prod[rows], scale=1 / 255)  # alpha 255: class kept
            cv2.copyTo(self._prod[rows], g[rows], rgba[rows])


def _ground_rows(cam) -> int:
    """The first image row (from the top) of ``cam`` whose pixels may see the ground plane below the
    camera (a row wholly above the horizon cannot; one row of margin)."""
    K, T = np.asarray(cam.K, float), np.asarray(cam.T_base_cam, float)
    u = np.array([0.0, cam.width - 1.0])
    for v in range(int(cam.height)):
        rays = np.stack([u, np.full(2, float(v)), np.ones(2)], 1) @ np.linalg.inv(K).T
        if np.any((rays @ T[:3, :3].T)[:, 2] < 0):
            return max(0, v - 1)
    return int(cam.height)


class CameraEffects:
    """A look's camera effects on the CPU (OpenCV, about 0.5 ms for four views): slight blur (3 x 3,
    each view on its own: a mix of the image and its [1 2 1] x [1 2 1] / 16 blur, weighted to have the
    spread of a Gaussian of sigma ``look.blur`` along each axis, the marginals of that Gaussian's
    3 x 3 kernel exactly; OpenCV's [1 2 1] path costs a third of a general kernel's), then exposure
    and vignetting (one gain map), then sensor noise (one of :data:`NOISE_FRAMES` precomputed
    patterns, chosen by the frame seed). On RGBA the alpha (the class) is kept. A blur too slight to
    change any 8-bit value (sigma below about 0.27 px) is skipped."""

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
        a = float(cv2.getGaussianKernel(3, look.blur)[0, 0]) if look.blur > 0 else 0.0
        self.mix = 4.0 * a  # weight of the [1 2 1] blur: marginal [a, 1 - 2a, a]
        # below this the blur changes no 8-bit value (|mix * (blurred - value)| < 0.5): skipped
        self.blurs = 255.0 * self.mix >= 0.5
        self._blurred: dict = {}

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
        if self.blurs:
            alpha = cv2.extractChannel(img, 3) if c == 4 else None
            b = self._blurred.get(img.shape)
            if b is None:
                b = self._blurred[img.shape] = np.empty_like(img)
            for i in range(self.V):
                rows = slice(i * self.H, (i + 1) * self.H)
                cv2.GaussianBlur(img[rows], (3, 3), 0, dst=b[rows])  # sigma 0 at 3 x 3: [1 2 1] / 4
            cv2.addWeighted(img, 1.0 - self.mix, b, self.mix, 0.0, dst=img)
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

