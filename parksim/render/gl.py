"""The OpenGL renderer: four surround views with RGB, metric z-depth and semantic classes.

moderngl on a headless EGL context (Mesa's llvmpipe on a CPU, the same code on a GPU). All static
geometry is uploaded once per scene; a frame only changes the ego pose. The four views are
viewports of one framebuffer, stacked top to bottom (front, left, right, rear), so each view is a
contiguous block of rows and one read-back per attachment serves all four:

* attachment 0, RGBA8: sRGB colour with the semantic class in alpha (lighting is baked per face
  on the CPU, so the fragment shader only copies);
* attachment 1, R32F: optical-frame z [m] (``+inf`` for sky, 0 where nothing was drawn);
* a 24-bit depth buffer for the z-test.

Back faces are culled, and each view draws only the scene chunks (one per car, wall, ...) whose
boxes meet its frustum. The projection flips rows so that read-back memory starts at the top row.
``LP_NUM_THREADS`` defaults to 0 (rasterise on the calling thread): one process per core.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass

os.environ.setdefault("LP_NUM_THREADS", "0")  # before Mesa starts: no rasteriser threads

import cv2
import numpy as np

from parksim.render.rig import CameraRig, e2e_parking_rig
from parksim.render.scene_mesh import SceneMesh, TriSoup, build_scene_mesh, shade, _polygon_fan, shadow_polygon

NEAR, FAR = 0.1, 2000.0
_N_PHASES = 4
_POOL_SIZE = 4
_PHASE_OFFSET = ((0.0, 0.0), (-2.0, -8.0), (-1.0, -4.0), (0.0, 0.0))  # solid, lines, marks, asphalt
_SHADOW_OFFSET = (-3.0, -12.0)  # the ego's shadow lies over every ground layer
_MAX_SHADOW_TRIS = 64

_VS_FLAT = """
#version 330
uniform mat4 mvp;
in vec3 in_pos;
in vec4 in_col;
flat out vec4 v_col;
void main() {
    gl_Position = mvp * vec4(in_pos, 1.0);
    v_col = in_col;
}
"""
_FS_FLAT = """
#version 330
flat in vec4 v_col;
layout(location = 0) out vec4 f_col;
layout(location = 1) out float f_depth;
// clip w is the optical-frame z, and gl_FragCoord.w = 1 / w (perspective-correct per pixel)
void main() { f_col = v_col; f_depth = 1.0 / gl_FragCoord.w; }
"""
_VS_SKY = """
#version 330
uniform mat4 mvp;
in vec3 in_pos;
in vec4 in_col;
out vec4 v_col;
void main() { gl_Position = mvp * vec4(in_pos, 1.0); v_col = in_col; }
"""
_FS_SKY = """
#version 330
in vec4 v_col;
layout(location = 0) out vec4 f_col;
layout(location = 1) out float f_depth;
void main() { f_col = v_col; f_depth = uintBitsToFloat(0x7F800000u); }
"""
_FS_SHADOW = """
#version 330
uniform float k;
layout(location = 0) out vec4 f_col;
layout(location = 1) out float f_depth;
void main() { f_col = vec4(k, k, k, 1.0); f_depth = 1.0; }
"""


class _Frame:
    """Read-back and output arrays of one frame; ``free()`` once no returned view is alive."""

    def __init__(self, n_views: int, height: int, width: int):
        self.rgba = np.empty((n_views * height, width, 4), np.uint8)
        self.z = np.empty((n_views * height, width), np.float32)
        self.rgb = np.empty((n_views, height, width, 3), np.uint8)
        self.sem = np.empty((n_views, height, width), np.uint8)

    def free(self) -> bool:
        # one reference from this object and one from getrefcount's argument: no views alive
        return sys.getrefcount(self.z) <= 2 and sys.getrefcount(self.rgb) <= 2 and sys.getrefcount(self.sem) <= 2


class RendererUnavailable(RuntimeError):
    """No OpenGL 3.3 context could be created (headless EGL missing or broken)."""


@dataclass(frozen=True)
class CameraImage:
    """One camera's frame: ``rgb`` (H, W, 3) uint8 sRGB; ``depth`` (H, W) float32 optical-frame z
    [m] (``inf`` for sky); ``semantic`` (H, W) uint8 classes of :mod:`parksim.render.scene_mesh`."""

    rgb: np.ndarray
    depth: np.ndarray
    semantic: np.ndarray


def create_context():
    """A standalone moderngl context on headless EGL, or :class:`RendererUnavailable`."""
    try:
        import moderngl
    except ImportError as e:  # pragma: no cover - moderngl is a hard dependency
        raise RendererUnavailable(f"moderngl is not installed: {e}") from e
    try:
        return moderngl.create_context(standalone=True, backend="egl", require=330)
    except Exception as e:
        raise RendererUnavailable(
            "cannot create a headless EGL OpenGL 3.3 context (on Debian/Ubuntu install libegl1 "
            f"libegl-mesa0 libgl1-mesa-dri): {type(e).__name__}: {e}") from e


def projection(K: np.ndarray, width: int, height: int, near: float = NEAR, far: float = FAR) -> np.ndarray:
    """(4, 4) clip-from-optical matrix matching ``K`` (pixel centres at integers), rows top first
    in window y (so read-back memory starts at the image's top row)."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    return np.array([
        [2 * fx / width, 0.0, (2 * cx + 1) / width - 1, 0.0],
        [0.0, 2 * fy / height, (2 * cy + 1) / height - 1, 0.0],
        [0.0, 0.0, (far + near) / (far - near), -2 * far * near / (far - near)],
        [0.0, 0.0, 1.0, 0.0],
    ])


def pose_matrix(x: float, y: float, yaw: float) -> np.ndarray:
    """(4, 4) ``map`` <- ``base_link`` for a rear-axle pose."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0, x], [s, c, 0, y], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _vertices(soup: TriSoup, colors: np.ndarray) -> np.ndarray:
    """Interleaved float32 xyz + 4 colour bytes per vertex (16 bytes)."""
    out = np.empty(len(soup) * 3, dtype=[("pos", "f4", 3), ("col", "u1", 4)])
    out["pos"] = soup.triangles.reshape(-1, 3)
    out["col"] = colors.reshape(-1, 4)
    return out


class Renderer:
    """Renders a scene's four surround views. ``scene``: a :class:`parksim.tasks.Scene` (its mesh
    is built here) or a ready :class:`SceneMesh`; ``rig`` defaults to E2E Parking's rig on the
    scene's vehicle. GPU buffers are made once; :meth:`render` only reads the pose.

    ``cull``: skip chunks outside a view's frustum; ``lod_distance`` [m]: chunks farther than this
    from a camera are drawn with their coarse stand-in (``inf`` turns that off). Visible chunks are
    drawn nearest first (ground last) through one multi-draw-indirect call per view.
    """

    def __init__(self, scene, rig: CameraRig | None = None, cull: bool = True, lod_distance: float = 20.0):
        if isinstance(scene, SceneMesh):
            mesh, vehicle = scene, None
        else:
            mesh, vehicle = build_scene_mesh(scene), scene.config.vehicle
        self.mesh = mesh
        self.rig = rig or e2e_parking_rig(vehicle)
        self.cull = cull
        self.lod_distance = float(lod_distance)
        self.names = self.rig.names
        self.W, self.H = self.rig.size
        self.ctx = ctx = create_context()
        import moderngl

        self._mgl = moderngl
        self._flat = ctx.program(vertex_shader=_VS_FLAT, fragment_shader=_FS_FLAT)
        self._sky = ctx.program(vertex_shader=_VS_SKY, fragment_shader=_FS_SKY)
        self._shadow = ctx.program(vertex_shader=_VS_FLAT, fragment_shader=_FS_SHADOW)
        self._shadow["k"].value = mesh.light.shadow
        n_views = len(self.rig)
        self._size = (self.W, self.H * n_views)
        self._color = ctx.renderbuffer(self._size, 4)
        self._zimg = ctx.renderbuffer(self._size, 1, dtype="f4")
        self._zbuf = ctx.depth_renderbuffer(self._size)
        self.fbo = ctx.framebuffer([self._color, self._zimg], self._zbuf)

        light = mesh.light
        self._objs = []
        self._vaos = {}

        def upload(name, soup, prog, reserve_tris=0):
            data = _vertices(soup, shade(soup, light)).tobytes() if len(soup) else None
            buf = ctx.buffer(data, reserve=0 if data else 48 * reserve_tris, dynamic=reserve_tris > 0)
            fmt = [(buf, "3f 4f1", "in_pos", "in_col")] if "in_col" in prog else [(buf, "3f 4x", "in_pos")]
            vao = ctx.vertex_array(prog, fmt)
            self._objs += [vao, buf]
            self._vaos[name] = (vao, buf)

        if len(mesh.solids):
            upload("solids", mesh.solids, self._flat)
        if len(mesh.sky):
            upload("sky", mesh.sky, self._sky)
        if len(mesh.ego):
            upload("ego", mesh.ego, self._flat)
            upload("ego_shadow", TriSoup.empty(), self._shadow, reserve_tris=_MAX_SHADOW_TRIS)
        self._ego_yaw = None
        self._ego_shadow_n = 0
        self._pool: list[_Frame] = []
        self._ego_shadow_box = None

        ch = mesh.chunks
        self._c_first = np.array([[c.first, c.lod_first] for c in ch], np.int64).reshape(-1, 2) * 3
        self._c_count = np.array([[c.count, c.lod_count] for c in ch], np.int64).reshape(-1, 2) * 3
        self._c_lo = np.array([c.lo for c in ch], float).reshape(-1, 3)
        self._c_hi = np.array([c.hi for c in ch], float).reshape(-1, 3)
        self._c_phase = np.array([c.phase for c in ch], np.int64)
        self._indirect = ctx.buffer(reserve=max(1, n_views * len(ch)) * 20, dynamic=True)
        self._objs.append(self._indirect)

        self._P = [projection(c.K, c.width, c.height) for c in self.rig]
        self._T_cam_base = [c.T_cam_base for c in self.rig]
        self._mvp_ego = [(P @ T).T.astype("f4").tobytes() for P, T in zip(self._P, self._T_cam_base)]
        ctx.enable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        ctx.front_face = "cw"  # the row flip in the projection mirrors the winding
        ctx.cull_face = "back"

    # ------------------------------------------------------------------ per frame

    def _update_ego(self, yaw: float) -> None:
        """Relight the ego and recast its shadow for a new heading (the sun turns in base_link)."""
        if self._ego_yaw == yaw or "ego" not in self._vaos:
            return
        self._ego_yaw = yaw
        light = self.mesh.light
        c, s = math.cos(yaw), math.sin(yaw)
        l = light.direction
        sun_base = np.array([c * l[0] + s * l[1], -s * l[0] + c * l[1], l[2]])
        self._vaos["ego"][1].write(_vertices(self.mesh.ego, shade(self.mesh.ego, light, sun_base)).tobytes())
        if len(self.mesh.ego_hull):
            poly = shadow_polygon(self.mesh.ego_hull, sun_base)
            fan = _polygon_fan(poly)[:_MAX_SHADOW_TRIS]
            soup = TriSoup.make(fan, (0.0, 0.0, 0.0), 0)
            self._vaos["ego_shadow"][1].write(_vertices(soup, shade(soup, light)).tobytes())
            self._ego_shadow_n = 3 * len(fan)
            self._ego_shadow_box = (np.array([*poly.min(0), 0.0])[None], np.array([*poly.max(0), 0.0])[None])

    def _visible(self, M_cam: np.ndarray, cam, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """(N,) bool: boxes ``lo``/``hi`` (N, 3) (in the frame ``M_cam`` maps to the optical
        frame) that may meet the view frustum (conservative plane test)."""
        tx, ty = (cam.width / 2 + 1) / cam.K[0, 0], (cam.height / 2 + 1) / cam.K[1, 1]
        planes = np.array([[1, 0, tx, 0], [-1, 0, tx, 0], [0, 1, ty, 0], [0, -1, ty, 0], [0, 0, 1, -NEAR]], float)
        planes = planes @ M_cam  # plane . (M p) = (plane M) . p
        n = planes[:, :3]
        pos = np.where(n[:, None, :] > 0, hi[None], lo[None])  # the box corner furthest along n
        d = np.einsum("pk,pnk->pn", n, pos) + planes[:, 3:4]
        return np.all(d >= 0, axis=0)

    def _commands(self, M_cam: np.ndarray, cam) -> np.ndarray:
        """(K, 5) uint32 indirect draw commands for one view (visible chunks by phase, nearest
        first, far ones as their stand-ins) and the (N_PHASES,) number of commands per phase."""
        n = len(self._c_phase)
        vis = self._visible(M_cam, cam, self._c_lo, self._c_hi) if self.cull else np.ones(n, bool)
        idx = np.flatnonzero(vis)
        eye = -M_cam[:3, :3].T @ M_cam[:3, 3]  # camera centre in map
        lo, hi = self._c_lo[idx], self._c_hi[idx]
        dist = np.linalg.norm(np.maximum(np.maximum(lo - eye, eye - hi), 0.0), axis=1)
        phase = self._c_phase[idx]
        order = np.lexsort((dist, phase))
        idx, dist, phase = idx[order], dist[order], phase[order]
        lod = (dist > self.lod_distance).astype(np.int64)
        cmd = np.zeros((len(idx), 5), np.uint32)
        cmd[:, 0] = self._c_count[idx, lod]
        cmd[:, 1] = 1
        cmd[:, 2] = self._c_first[idx, lod]
        return cmd, np.bincount(phase, minlength=_N_PHASES)

    def draw(self, pose) -> None:
        """Draw the four views for the rear-axle ``pose`` (x, y, yaw) into the framebuffer."""
        mgl = self._mgl
        x, y, yaw = (float(v) for v in pose)
        self._update_ego(yaw)
        T_base_map = np.linalg.inv(pose_matrix(x, y, yaw))
        ctx, fbo, vaos = self.ctx, self.fbo, self._vaos
        Ms = [T @ T_base_map for T in self._T_cam_base]
        cmds = [self._commands(M, cam) for M, cam in zip(Ms, self.rig)] if "solids" in vaos else []
        if cmds:
            self._indirect.write(np.concatenate([c for c, _ in cmds]).tobytes())
        fbo.use()
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        offset = 0
        for i, cam in enumerate(self.rig):
            fbo.viewport = (0, i * self.H, self.W, self.H)
            mvp = (self._P[i] @ Ms[i]).T.astype("f4").tobytes()
            if "ego" in vaos:
                self._flat["mvp"].write(self._mvp_ego[i])
                vaos["ego"][0].render(mgl.TRIANGLES)
            if cmds:
                self._flat["mvp"].write(mvp)
                for phase, n in enumerate(cmds[i][1]):
                    if n:
                        ctx.polygon_offset = _PHASE_OFFSET[phase]
                        vaos["solids"][0].render_indirect(self._indirect, mgl.TRIANGLES, count=int(n), first=offset)
                        offset += int(n)
                ctx.polygon_offset = (0.0, 0.0)
            if self._ego_shadow_n and self._visible(self._T_cam_base[i], cam, *self._ego_shadow_box)[0]:
                ctx.polygon_offset = _SHADOW_OFFSET
                ctx.depth_func = "<="
                ctx.enable(mgl.BLEND)
                ctx.blend_func = (mgl.DST_COLOR, mgl.ZERO, mgl.ZERO, mgl.ONE)
                fbo.depth_mask = False
                self._shadow["mvp"].write(self._mvp_ego[i])
                vaos["ego_shadow"][0].render(mgl.TRIANGLES, vertices=self._ego_shadow_n)
                fbo.depth_mask = True
                ctx.disable(mgl.BLEND)
                ctx.depth_func = "<"
                ctx.polygon_offset = (0.0, 0.0)
            if "sky" in vaos:
                self._sky["mvp"].write(mvp)
                vaos["sky"][0].render(mgl.TRIANGLES)

    def _frame(self) -> "_Frame":
        """A set of read-back and output arrays that no caller holds any more (else a new one):
        reusing memory avoids page faults on megabytes of fresh pages every frame."""
        for f in self._pool:
            if f.free():
                return f
        f = _Frame(len(self.rig), self.H, self.W)
        if len(self._pool) < _POOL_SIZE:
            self._pool.append(f)
        return f

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        """Read the framebuffer back: RGBA (V*H, W, 4) uint8 (alpha = class) and z (V*H, W) float32,
        views stacked top to bottom in rig order. Fresh arrays each call."""
        rgba = np.empty((self._size[1], self._size[0], 4), np.uint8)
        z = np.empty((self._size[1], self._size[0]), np.float32)
        self.fbo.read_into(rgba, components=4, attachment=0)
        self.fbo.read_into(z, components=1, attachment=1, dtype="f4")
        return rgba, z

    def render(self, pose) -> dict[str, CameraImage]:
        """The four views at the rear-axle ``pose`` (x, y, yaw) in ``map``: name -> :class:`CameraImage`.
        The arrays are the caller's: later frames never overwrite them."""
        self.draw(pose)
        f = self._frame()
        self.fbo.read_into(f.rgba, components=4, attachment=0)
        self.fbo.read_into(f.z, components=1, attachment=1, dtype="f4")
        out = {}
        H = self.H
        for i, name in enumerate(self.names):
            tile = f.rgba[i * H:(i + 1) * H]
            cv2.cvtColor(tile, cv2.COLOR_RGBA2RGB, dst=f.rgb[i])
            cv2.extractChannel(tile, 3, dst=f.sem[i])
            out[name] = CameraImage(f.rgb[i], f.z[i * H:(i + 1) * H], f.sem[i])
        return out

    def close(self) -> None:
        """Free the GL objects and the context."""
        if self.ctx is None:
            return
        for o in self._objs + [self.fbo, self._color, self._zimg, self._zbuf, self._flat, self._sky, self._shadow]:
            o.release()
        self.ctx.release()
        self.ctx = None

    def __enter__(self) -> "Renderer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
