"""The renderer's passes for a look other than ``plain`` (:mod:`parksim.render.gl` calls them):

* the ego lit by a coloured sun and sky (:data:`VS_EGO_COLOR`, in its vertex shader as ever);
* :meth:`LookPasses.ground`, per view, multiplies the ground's colour by the look's textures
  (:class:`parksim.render.looks.GroundDetail`): one quad on z = 0 drawn like the ego's shadow,
  over every ground decal, hidden by whatever stands on the ground, colour only;
* :meth:`LookPasses.camera`, once per frame over all views: slight blur (four bilinear taps,
  kept inside each view), vignetting and exposure (in linear light), then sensor noise (a hash of
  the pixel and a frame seed, the seed a hash of the pose and the look's seed, so the same pose
  gives the same frame). RGB only: the class in alpha and the depth attachment are masked out.
"""

from __future__ import annotations

import zlib

import numpy as np

VS_EGO_COLOR = """
#version 330
uniform mat4 mvp;
uniform vec3 sun_dir;  // towards the sun, in base_link
uniform vec3 light;    // sun, sky and ground irradiance (linear)
uniform vec3 sun_col;
uniform vec3 sky_col;
uniform vec3 bounce_col;
in vec3 in_pos;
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
    vec3 k = light.y * (0.5 + 0.5 * in_nrm.z) * sky_col + light.z * (0.5 - 0.5 * in_nrm.z) * bounce_col
             + light.x * max(dot(in_nrm, sun_dir), 0.0) * sun_col;
    v_col = vec4(srgb(in_alb.a > 0.5 ? in_alb.rgb : in_alb.rgb * k), in_cls / 255.0);
}
"""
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
uniform sampler2D grain;
uniform vec4 lot_map;    // origin x, y [m]; texels per metre over the texture's size in x, y
uniform float grain_map; // grain tiles per metre
in vec2 v_xy;
layout(location = 0) out vec4 f_col;
void main() {
    vec3 m = texture(lot, (v_xy - lot_map.xy) * lot_map.zw).rgb * texture(grain, v_xy * grain_map).r;
    f_col = vec4(m, 1.0);
}
"""
_VS_SCREEN = """
#version 330
in vec2 in_pos;
void main() { gl_Position = vec4(in_pos, 0.0, 1.0); }
"""
_FS_CAMERA = """
#version 330
uniform sampler2D src;
uniform vec2 size;      // framebuffer width, height [px]
uniform float view_h;   // rows per view
uniform float tap;      // blur tap offset [px] (a variance of tap px^2)
uniform float gain;     // 2^exposure
uniform float vig;      // fall-off at the corners
uniform float noise;    // standard deviation
uniform uint seed;
layout(location = 0) out vec4 f_col;
uint hash(uint x) { x ^= x >> 16; x *= 0x7feb352du; x ^= x >> 15; x *= 0x846ca68bu; x ^= x >> 16; return x; }
void main() {
    vec2 p = gl_FragCoord.xy;
    float v0 = floor(p.y / view_h) * view_h;
    vec3 c;
    if (tap > 0.0) {
        vec2 lo = vec2(0.5, v0 + 0.5), hi = vec2(size.x - 0.5, v0 + view_h - 0.5);
        c = texture(src, clamp(p + vec2(tap, tap), lo, hi) / size).rgb + texture(src, clamp(p + vec2(-tap, tap), lo, hi) / size).rgb
          + texture(src, clamp(p + vec2(tap, -tap), lo, hi) / size).rgb + texture(src, clamp(p - vec2(tap, tap), lo, hi) / size).rgb;
        c *= 0.25;
    } else {
        c = texelFetch(src, ivec2(p), 0).rgb;
    }
    vec2 l = vec2(p.x / size.x, (p.y - v0) / view_h) * 2.0 - 1.0;
    float r2 = 0.5 * dot(l, l);  // 1 at the corners
    c = pow(pow(c, vec3(2.2)) * (gain * (1.0 - vig * r2 * r2)), vec3(1.0 / 2.2));
    uint h = hash(uint(p.x) ^ hash(uint(p.y) ^ hash(seed)));
    float n = (float(h & 0xFFFFu) + float(h >> 16u)) / 65535.0 - 1.0;  // triangular, sd 0.408
    c += (noise * 2.449) * n * (0.4 + 0.6 * sqrt(c));
    f_col = vec4(clamp(c, 0.0, 1.0), 0.0);
}
"""
_RGB_ONLY = [(True, True, True, False), (False, False, False, False)]
_ALL = [(True,) * 4] * 2
GROUND_OFFSET = (-3.0, -12.0)  # as the ego's shadow: over every ground decal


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
            self.lot = keep(ctx.texture((W, H), 3, np.ascontiguousarray(d.lot).tobytes()))
            self.lot.repeat_x = self.lot.repeat_y = False
            self.grain = keep(ctx.texture(d.grain.shape[::-1], 1, np.ascontiguousarray(d.grain).tobytes()))
            self.grain.build_mipmaps()
            self.grain.filter = (moderngl.LINEAR_MIPMAP_NEAREST, moderngl.LINEAR)
            prog["lot"].value, prog["grain"].value = 0, 1
            prog["lot_map"].value = (d.origin[0], d.origin[1], 1.0 / (W * d.texel), 1.0 / (H * d.texel))
            prog["grain_map"].value = 1.0 / (d.grain.shape[0] * d.grain_texel)
            x0, y0, x1, y1 = mesh.ground_extent
            quad = np.array([[x0, y0, 0], [x1, y0, 0], [x1, y1, 0], [x0, y0, 0], [x1, y1, 0], [x0, y1, 0]], "f4")
            buf = keep(ctx.buffer(quad.tobytes()))
            self.ground_prog = prog
            self.ground_vao = keep(ctx.vertex_array(prog, [(buf, "3f", "in_pos")]))
        self.camera_vao = None
        if self.look.has_camera_effects:
            prog = keep(ctx.program(vertex_shader=_VS_SCREEN, fragment_shader=_FS_CAMERA))
            W, H = renderer._size
            self.copy = keep(ctx.texture((W, H), 4))
            self.copy.repeat_x = self.copy.repeat_y = False
            prog["src"].value = 2
            prog["size"].value = (float(W), float(H))
            prog["view_h"].value = float(renderer.H)
            prog["tap"].value = float(self.look.blur) ** 2
            prog["gain"].value = 2.0 ** self.look.exposure
            prog["vig"].value = float(self.look.vignetting)
            prog["noise"].value = float(self.look.noise)
            tri = np.array([[-1, -1], [3, -1], [-1, 3]], "f4")
            buf = keep(ctx.buffer(tri.tobytes()))
            self.camera_prog = prog
            self.camera_vao = keep(ctx.vertex_array(prog, [(buf, "2f", "in_pos")]))

    def ground(self, mvp: bytes) -> None:
        """Multiply the ground of the current viewport by the look's textures."""
        if self.ground_vao is None:
            return
        mgl, ctx, fbo = self._mgl, self.r.ctx, self.r.fbo
        ctx.polygon_offset = GROUND_OFFSET
        ctx.depth_func = "<="
        ctx.enable(mgl.BLEND)
        ctx.blend_func = (mgl.DST_COLOR, mgl.ZERO)
        fbo.depth_mask = False
        fbo.color_mask = _RGB_ONLY
        self.lot.use(0)
        self.grain.use(1)
        self.ground_prog["mvp"].write(mvp)
        self.ground_vao.render(mgl.TRIANGLES)
        fbo.color_mask = _ALL
        fbo.depth_mask = True
        ctx.disable(mgl.BLEND)
        ctx.depth_func = "<"
        ctx.polygon_offset = (0.0, 0.0)

    def camera(self, pose) -> None:
        """Apply the look's camera effects to the whole framebuffer (every view)."""
        if self.camera_vao is None:
            return
        mgl, ctx, fbo = self._mgl, self.r.ctx, self.r.fbo
        ctx.copy_framebuffer(self.copy, fbo)
        fbo.use()
        W, H = self.r._size
        fbo.viewport = (0, 0, W, H)
        ctx.disable(mgl.DEPTH_TEST)
        fbo.depth_mask = False
        fbo.color_mask = _RGB_ONLY
        self.copy.use(2)
        self.camera_prog["seed"].value = frame_seed(pose, self.look.seed)
        self.camera_vao.render(mgl.TRIANGLES)
        fbo.color_mask = _ALL
        fbo.depth_mask = True
        ctx.enable(mgl.DEPTH_TEST)


def needs_passes(mesh) -> bool:
    """Whether ``mesh``'s look draws ground detail or camera effects."""
    return mesh.ground_detail is not None or mesh.look.has_camera_effects

