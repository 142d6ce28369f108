"""The OpenGL renderer: four surround views with RGB, metric z-depth and semantic classes.

moderngl on a headless EGL context (Mesa's llvmpipe on a CPU; the same code runs on a GPU). All
static geometry is uploaded once per scene; a frame only changes the ego pose. The four views are
viewports of one framebuffer, stacked top to bottom in rig order, so each view is a contiguous
block of rows and one read-back per attachment serves all four:

* attachment 0, RGBA8: sRGB colour with the semantic class in alpha (lighting is baked per face
  on the CPU, so the fragment shader only copies a flat colour);
* attachment 1, R32F: optical-frame z [m], ``1 / gl_FragCoord.w`` (``inf`` for sky, 0 where
  nothing was drawn);
* a 24-bit depth buffer for the z-test.

Where the time goes (llvmpipe, one core, this lot): about 3 ms of a ~4.5 ms frame is pixel work
(parked cars ~2 ms, ground decals ~1 ms), 0.65 ms vertex work, 0.5 ms read-back and splitting,
0.35 ms background copy and clears, ~0.3 ms Python. So: back faces are culled; each view draws only
the chunks (one per car, wall, ground tile...) whose boxes meet its frustum, nearest first so that
hidden pixels fail the early depth test, in one multi-draw-indirect call per draw phase; cars
beyond ``lod_distance`` are drawn as stand-ins without hubs, lights and tyre treads; the flat
ground and the sky, which a car on flat ground always sees the same way, are copied in from a
per-camera background instead of being drawn (that alone saved ~1.4 ms; CDT-triangulating the
whole ground instead had cost 2.5 ms in slivers); the ego is lit in its vertex shader; and
read-back memory is recycled (fresh megabytes each frame cost ~1.5 ms in page faults).
``LP_NUM_THREADS`` defaults to 0 (rasterise on the calling thread; a value set by the user is
kept): run one process per core. Measured while recording episodes (bench/bench_render.py
--episode), rasteriser threads (1 or 2) never lowered the CPU time per frame, neither for one
process nor for two concurrent ones, and often raised it by 1-3 ms. :meth:`Renderer.render_stacked`
hands back the read-back itself (no per-view splitting), the cheapest for a recorder.
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass

os.environ.setdefault("LP_NUM_THREADS", "0")  # before Mesa starts: no rasteriser threads

import cv2
import numpy as np

from parksim.render.ground import background as camera_background
from parksim.render.look_passes import VS_EGO, VS_EGO_COLOR, LookPasses, multiply_pass, needs_passes, set_ego_light
from parksim.render.rig import CameraRig, e2e_parking_rig
from parksim.render.scene_mesh import PHASE_ASPHALT, SceneMesh, _polygon_fan, scene_mesh, shadow_polygon
from parksim.render.soup import TriSoup, shade

NEAR, FAR = 0.1, 2000.0
N_PHASES = 4
_PHASE_OFFSET = ((0.0, 0.0), (-2.0, -8.0), (-1.0, -4.0), (0.0, 0.0))  # solid, lines, marks, asphalt
_MAX_SHADOW_TRIS = 64
_POOL_SIZE = 4
YAW_STEP = math.radians(0.25)  # the ego's lighting and shadow follow the heading in these steps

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
uniform vec3 k;
layout(location = 0) out vec4 f_col;
layout(location = 1) out float f_depth;
void main() { f_col = vec4(k, 1.0); f_depth = 0.0; }  // masked out
"""


class RendererUnavailable(RuntimeError):
    """No OpenGL 3.3 context could be created (headless EGL missing or broken)."""


@dataclass(frozen=True)
class CameraImage:
    """One camera's frame: ``rgb`` (H, W, 3) uint8 sRGB; ``depth`` (H, W) float32 optical-frame z
    [m] (``inf`` for sky); ``semantic`` (H, W) uint8 classes of :mod:`parksim.render.scene_mesh`.
    ``depth`` and ``semantic`` are None in a frame rendered with ``Renderer.render(pose, depth=False)``."""

    rgb: np.ndarray
    depth: np.ndarray | None
    semantic: np.ndarray | None


class _Frame:
    """Read-back and output arrays of one frame; ``free()`` once no returned view is alive."""

    def __init__(self, n_views: int, height: int, width: int):
        self.rgba = np.empty((n_views * height, width, 4), np.uint8)
        self.z = np.empty((n_views * height, width), np.float32)
        self.rgb = np.empty((n_views, height, width, 3), np.uint8)
        self.sem = np.empty((n_views, height, width), np.uint8)

    def free(self) -> bool:
        # one reference from this object, one from getrefcount's argument: no view is alive
        return (sys.getrefcount(self.rgba) <= 2 and sys.getrefcount(self.z) <= 2 and sys.getrefcount(self.rgb) <= 2
                and sys.getrefcount(self.sem) <= 2)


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


def frustum_planes(cam) -> np.ndarray:
    """(5, 4) inward planes ``n . p + d >= 0`` of ``cam``'s view frustum in its optical frame
    (left, right, top, bottom with one pixel of margin, near)."""
    tx, ty = (cam.width / 2 + 1) / cam.K[0, 0], (cam.height / 2 + 1) / cam.K[1, 1]
    return np.array([[1, 0, tx, 0], [-1, 0, tx, 0], [0, 1, ty, 0], [0, -1, ty, 0], [0, 0, 1, -NEAR]], float)


def frustum_test(M_cam: np.ndarray, planes: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Boxes ``lo``/``hi`` (..., N, 3) that may meet the frustum ``planes`` (..., 5, 4), the boxes
    given in the frame that ``M_cam`` (..., 4, 4) maps to the optical frame: (..., N) bool
    (conservative: a box is out only when wholly behind one plane)."""
    pl = planes @ M_cam  # plane . (M p) = (plane M) . p
    n = pl[..., :3]
    pos = np.where(n[..., :, None, :] > 0, hi[..., None, :, :], lo[..., None, :, :])  # corners farthest along n
    return np.all(np.einsum("...pk,...pnk->...pn", n, pos) + pl[..., 3:4] >= 0, axis=-2)


class Renderer:
    """Renders a scene's surround views. ``scene``: a :class:`parksim.tasks.Scene` (its mesh is
    built here) or a ready :class:`SceneMesh`; ``rig`` defaults to E2E Parking's rig on the
    scene's vehicle. GPU buffers are made once; :meth:`render` only reads the pose.

    ``background``: show the ground plane z = 0 and the sky as per-camera background images
    (exact for a car on flat ground) instead of drawing the asphalt chunks and the sky mesh.
    ``cull``: skip chunks outside a view's frustum. ``lod_distance`` [m]: chunks farther than this
    from a camera are drawn as their coarse stand-ins (``inf``: never).
    """

    def __init__(self, scene, rig: CameraRig | None = None, background: bool = True, cull: bool = True,
                 lod_distance: float = 12.0):
        if isinstance(scene, SceneMesh):
            mesh, vehicle = scene, None
        else:
            mesh, vehicle = scene_mesh(scene), scene.config.vehicle
        self.mesh = mesh
        self.rig = rig or e2e_parking_rig(vehicle)
        self.names = self.rig.names
        self.W, self.H = self.rig.size
        self.use_background = background
        self.cull = cull
        self.lod_distance = float(lod_distance)
        self.ctx = ctx = create_context()
        import moderngl

        self._mgl = moderngl
        self._objs: list = []
        self._flat = self._keep(ctx.program(vertex_shader=_VS_FLAT, fragment_shader=_FS_FLAT))
        self._sky = self._keep(ctx.program(vertex_shader=_VS_SKY, fragment_shader=_FS_SKY))
        self._shadow = self._keep(ctx.program(vertex_shader=_VS_FLAT, fragment_shader=_FS_SHADOW))
        self._shadow["k"].value = mesh.light.shadow
        V = len(self.rig)
        self._size = (self.W, self.H * V)
        attachments = [self._keep(ctx.renderbuffer(self._size, 4)), self._keep(ctx.renderbuffer(self._size, 1, dtype="f4"))]
        self.fbo = self._keep(ctx.framebuffer(attachments, self._keep(ctx.depth_renderbuffer(self._size))))
        self._bg_fbo = None
        if background:
            bg = [camera_background(c, mesh.light, mesh.look.asphalt) for c in self.rig]
            tex_c = self._keep(ctx.texture(self._size, 4, np.concatenate([b[0] for b in bg]).tobytes()))
            tex_z = self._keep(ctx.texture(self._size, 1, np.concatenate([b[1] for b in bg]).tobytes(), dtype="f4"))
            self._bg_fbo = self._keep(ctx.framebuffer([tex_c, tex_z]))

        self._vaos: dict = {}
        if len(mesh.solids):
            self._upload("solids", mesh.solids, self._flat)
        if len(mesh.sky) and not background:
            self._upload("sky", mesh.sky, self._sky)
        if len(mesh.ego):
            self._upload_ego(mesh.ego)
            self._upload("ego_shadow", TriSoup.empty(), self._shadow, reserve_tris=_MAX_SHADOW_TRIS)
        self._ego_yaw_q = None
        self._ego_shadow_n = 0
        self._ego_shadow_views = np.zeros(len(self.rig), bool)  # which views see the ego's shadow
        self._pool: list[_Frame] = []
        self._look = LookPasses(self) if needs_passes(mesh) else None  # parksim.render.look_passes

        ch = [c for c in mesh.chunks if not (background and c.phase == PHASE_ASPHALT)]
        self._c_first = np.array([[c.first, c.lod_first] for c in ch], np.int64).reshape(-1, 2) * 3
        self._c_count = np.array([[c.count, c.lod_count] for c in ch], np.int64).reshape(-1, 2) * 3
        self._c_lo = np.array([c.lo for c in ch], float).reshape(-1, 3)
        self._c_hi = np.array([c.hi for c in ch], float).reshape(-1, 3)
        self._c_phase = np.array([c.phase for c in ch], np.int64)
        self._indirect = self._keep(ctx.buffer(reserve=max(1, V * len(ch)) * 20, dynamic=True))

        self._planes = np.stack([frustum_planes(c) for c in self.rig])  # (V, 5, 4)
        self._multi_draw = ctx.version_code >= 430 or "GL_ARB_multi_draw_indirect" in ctx.extensions
        self._P = [projection(c.K, c.width, c.height) for c in self.rig]
        self._T_cam_base = [c.T_cam_base for c in self.rig]
        self._mvp_ego = [(P @ T).T.astype("f4").tobytes() for P, T in zip(self._P, self._T_cam_base)]
        ctx.enable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)
        ctx.front_face = "cw"  # the row flip in the projection mirrors the winding
        ctx.cull_face = "back"

    def _keep(self, obj):
        self._objs.append(obj)
        return obj

    def _upload(self, name: str, soup: TriSoup, prog, reserve_tris: int = 0) -> None:
        data = _vertices(soup, shade(soup, self.mesh.light)).tobytes() if len(soup) else None
        buf = self._keep(self.ctx.buffer(data, reserve=0 if data else 48 * reserve_tris, dynamic=reserve_tris > 0))
        fmt = [(buf, "3f 4f1", "in_pos", "in_col")] if "in_col" in prog else [(buf, "3f 4x", "in_pos")]
        self._vaos[name] = (self._keep(self.ctx.vertex_array(prog, fmt)), buf)

    def _upload_ego(self, e: TriSoup) -> None:
        """The ego's triangles with normals and albedo: lit in the vertex shader, since the sun
        turns in base_link as the ego turns."""
        light = self.mesh.light
        vs = VS_EGO if light.white else VS_EGO_COLOR
        self._ego_prog = self._keep(self.ctx.program(vertex_shader=vs, fragment_shader=_FS_FLAT))
        self._ego_prog["light"].value = (light.sun, light.sky, light.ground)
        if not light.white:
            set_ego_light(self._ego_prog, light)
        data = np.empty(len(e) * 3, dtype=[("pos", "f4", 3), ("nrm", "f4", 3), ("alb", "f4", 4), ("cls", "f4")])
        data["pos"] = e.triangles.reshape(-1, 3)
        data["nrm"] = np.repeat(e.normals, 3, axis=0)
        data["alb"][:, :3] = e.albedo.reshape(-1, 3)
        data["alb"][:, 3] = np.repeat(e.emissive, 3).astype(np.float32)
        data["cls"] = np.repeat(e.cls, 3)
        buf = self._keep(self.ctx.buffer(data.tobytes()))
        fmt = [(buf, "3f 3f 4f 1f", "in_pos", "in_nrm", "in_alb", "in_cls")]
        self._vaos["ego"] = (self._keep(self.ctx.vertex_array(self._ego_prog, fmt)), buf)

    # ------------------------------------------------------------------ per frame

    def _update_ego(self, yaw: float) -> None:
        """Turn the sun for the ego's heading (its lighting is computed in its vertex shader) and
        recast its shadow. The heading is rounded to :data:`YAW_STEP` (the result depends on the
        pose alone)."""
        q = round(yaw / YAW_STEP)
        if self._ego_yaw_q == q or "ego" not in self._vaos:
            return
        self._ego_yaw_q = q
        light, yq = self.mesh.light, q * YAW_STEP
        c, s = math.cos(yq), math.sin(yq)
        d = light.direction
        sun_base = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]])
        self._ego_prog["sun_dir"].value = tuple(float(v) for v in sun_base)
        if len(self.mesh.ego_hull):
            poly = shadow_polygon(self.mesh.ego_hull, sun_base)
            fan = np.asarray(_polygon_fan(poly)[:_MAX_SHADOW_TRIS], np.float32)
            data = np.zeros((len(fan) * 3, 4), np.float32)
            data[:, :3] = fan.reshape(-1, 3)
            self._vaos["ego_shadow"][1].write(data.tobytes())
            self._ego_shadow_n = 3 * len(fan)
            lo, hi = np.array([[*poly.min(0), 0.0]]), np.array([[*poly.max(0), 0.0]])
            self._ego_shadow_views = frustum_test(np.stack(self._T_cam_base), self._planes, lo, hi)[:, 0]

    def _commands(self, Ms: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Indirect draw commands for every view: (K, 5) uint32 rows ``count, 1, first, 0, 0``,
        view by view, each view's visible chunks by phase and nearest first (far ones as their
        stand-ins); and (V, N_PHASES) commands per view and phase."""
        n, V = len(self._c_phase), len(Ms)
        M = np.stack(Ms)  # (V, 4, 4) map -> optical
        if self.cull:
            vis = frustum_test(M, self._planes, self._c_lo, self._c_hi)
        else:
            vis = np.ones((V, n), bool)
        eye = -np.einsum("vji,vj->vi", M[:, :3, :3], M[:, :3, 3])  # camera centres in map
        gap = np.maximum(np.maximum(self._c_lo[None] - eye[:, None], eye[:, None] - self._c_hi[None]), 0.0)
        dist = np.sqrt(np.einsum("vnk,vnk->vn", gap, gap))
        cmds, counts = [], np.zeros((V, N_PHASES), np.int64)
        for v in range(V):
            idx = np.flatnonzero(vis[v])
            d, phase = dist[v, idx], self._c_phase[idx]
            order = np.lexsort((d, phase))
            idx, d = idx[order], d[order]
            lod = (d > self.lod_distance).astype(np.int64)
            cmd = np.zeros((len(idx), 5), np.uint32)
            cmd[:, 0] = self._c_count[idx, lod]
            cmd[:, 1] = 1
            cmd[:, 2] = self._c_first[idx, lod]
            cmds.append(cmd)
            counts[v] = np.bincount(phase, minlength=N_PHASES)
        return np.concatenate(cmds), counts

    def draw(self, pose) -> None:
        """Draw every view for the rear-axle ``pose`` (x, y, yaw) in ``map`` into the framebuffer (a look's
        ground texture and camera effects are applied to the read-back: :meth:`render`)."""
        with self.ctx:  # make this renderer's context current (another one may have been)
            self._draw(pose)

    def _draw(self, pose) -> list[np.ndarray]:
        """Draw the views; the views' map -> optical transforms."""
        mgl = self._mgl
        x, y, yaw = (float(v) for v in pose)
        self._update_ego(yaw)
        T_base_map = np.linalg.inv(pose_matrix(x, y, yaw))
        ctx, fbo, vaos = self.ctx, self.fbo, self._vaos
        Ms = [T @ T_base_map for T in self._T_cam_base]
        counts = None
        if "solids" in vaos and len(self._c_phase):
            cmds, counts = self._commands(Ms)
            self._indirect.write(cmds.tobytes())
        fbo.use()
        if self._bg_fbo is not None:
            ctx.copy_framebuffer(fbo, self._bg_fbo)
            fbo.color_mask = [(False,) * 4] * 2
            fbo.clear(depth=1.0)
            fbo.color_mask = [(True,) * 4] * 2
        else:
            fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        offset = 0
        for i in range(len(self.rig)):
            fbo.viewport = (0, i * self.H, self.W, self.H)
            mvp = (self._P[i] @ Ms[i]).T.astype("f4").tobytes()
            if "ego" in vaos:
                self._ego_prog["mvp"].write(self._mvp_ego[i])
                vaos["ego"][0].render(mgl.TRIANGLES)
            if counts is not None:
                self._flat["mvp"].write(mvp)
                for phase, n in enumerate(counts[i]):
                    if n:
                        ctx.polygon_offset = _PHASE_OFFSET[phase]
                        if self._multi_draw:
                            vaos["solids"][0].render_indirect(self._indirect, mgl.TRIANGLES, count=int(n), first=offset)
                        else:  # GL < 4.3: one draw per command
                            for count, _, first, _, _ in cmds[offset:offset + int(n)]:
                                vaos["solids"][0].render(mgl.TRIANGLES, vertices=int(count), first=int(first))
                        offset += int(n)
                ctx.polygon_offset = (0.0, 0.0)
            if self._ego_shadow_n and self._ego_shadow_views[i]:
                self._draw_ego_shadow(i)
            if "sky" in vaos:
                self._sky["mvp"].write(mvp)
                vaos["sky"][0].render(mgl.TRIANGLES)
        return Ms

    def _draw_ego_shadow(self, i: int) -> None:
        """Multiply the ground under the ego's shadow by the shadow factor (the colour mask keeps
        the class in alpha and the z attachment; the polygon offset puts it over every decal)."""
        with multiply_pass(self.ctx, self.fbo):
            self._shadow["mvp"].write(self._mvp_ego[i])
            self._vaos["ego_shadow"][0].render(self._mgl.TRIANGLES, vertices=self._ego_shadow_n)

    def _frame(self) -> _Frame:
        """Arrays that no caller holds any more, else new ones (recycling avoids page faults)."""
        for f in self._pool:
            if f.free():
                return f
        f = _Frame(len(self.rig), self.H, self.W)
        if len(self._pool) < _POOL_SIZE:
            self._pool.append(f)
        return f

    def render_stacked(self, pose) -> tuple[np.ndarray, np.ndarray]:
        """The views at the rear-axle ``pose`` as read back, stacked in rig order (view ``i`` is
        rows ``i * H`` to ``(i + 1) * H``): ``rgba`` (V * H, W, 4) uint8 sRGB with the semantic
        class in alpha, and ``z`` (V * H, W) float32 optical-frame z [m]. The cheapest read-back
        (no splitting); the arrays belong to the caller, as with :meth:`render`."""
        f = self._frame()
        Ms = self._read(f, pose)
        if self._look is not None:
            self._look.ground(Ms, f.rgba)
            self._look.camera(pose, f.rgba)
        return f.rgba, f.z

    def _read(self, f: _Frame, pose, depth: bool = True) -> list[np.ndarray]:
        with self.ctx:
            Ms = self._draw(pose)
            self.fbo.read_into(f.rgba, components=4, attachment=0)
            if depth:
                self.fbo.read_into(f.z, components=1, attachment=1, dtype="f4")
        return Ms

    def render(self, pose, depth: bool = True) -> dict[str, CameraImage]:
        """The views at the rear-axle ``pose`` (x, y, yaw) in ``map``: name -> :class:`CameraImage`.
        The arrays belong to the caller: later frames never overwrite them. ``depth=False`` reads back
        the colour only (``depth`` and ``semantic`` None; the RGB is the same): what a planner that sees
        RGB needs, a little cheaper (rasterising, not the read-back, is the cost: ``bench/bench_render.py``)."""
        f = self._frame()
        Ms = self._read(f, pose, depth)
        V, H, W = len(self.rig), self.H, self.W
        sem = f.sem.reshape(V * H, W)
        if self._look is not None:
            cv2.extractChannel(f.rgba, 3, dst=sem)
            self._look.ground(Ms, f.rgba, sem)
        cv2.cvtColor(f.rgba, cv2.COLOR_RGBA2RGB, dst=f.rgb.reshape(V * H, W, 3))
        if self._look is not None:
            self._look.camera(pose, f.rgb.reshape(V * H, W, 3))
        if not depth:
            return {name: CameraImage(f.rgb[i], None, None) for i, name in enumerate(self.names)}
        if self._look is None:
            cv2.extractChannel(f.rgba, 3, dst=sem)
        return {name: CameraImage(f.rgb[i], f.z[i * H:(i + 1) * H], f.sem[i]) for i, name in enumerate(self.names)}

    def close(self) -> None:
        """Free the GL objects and the context (idempotent)."""
        if self.ctx is None:
            return
        with self.ctx:
            for o in reversed(self._objs):
                o.release()
        self._objs.clear()
        self.ctx.release()
        self.ctx = None

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

