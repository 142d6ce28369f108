"""An independent depth oracle for the renderer tests: the triangles of an exported scene mesh, the optical
z of each pixel's ray cast into map-frame triangles and the ground plane (Moller-Trumbore, no OpenGL), and
the pixels where a rendered depth can be held to it (away from silhouette edges)."""

import cv2
import numpy as np
import trimesh

from parksim.render.gl import pose_matrix


def glb_solids(path) -> np.ndarray:
    """(T, 3, 3) map-frame triangles of the exported solids and ego (the ground is the plane z = 0)."""
    sc = trimesh.load(path)
    tris = []
    for node in sc.graph.nodes_geometry:
        T, name = sc.graph[node]
        if name in ("solids", "ego"):
            v = trimesh.transform_points(sc.geometry[name].vertices, T)
            tris.append(v[sc.geometry[name].faces])
    return np.concatenate(tris)


def ray_depths(tri: np.ndarray, cam, pose, uv: np.ndarray) -> np.ndarray:
    """Optical z of the first front face of ``tri`` ((T, 3, 3) map-frame triangles), or of the ground z = 0,
    along the ray of each pixel ``uv`` (N, 2) of ``cam`` at the rear-axle ``pose``; ``inf`` where it meets
    neither."""
    T_map_cam = pose_matrix(*pose) @ cam.T_base_cam
    d = np.column_stack([uv, np.ones(len(uv))]) @ np.linalg.inv(cam.K).T @ T_map_cam[:3, :3].T  # optical z = 1
    o = T_map_cam[:3, 3]
    best = np.where(d[:, 2] < 0, -o[2] / np.minimum(d[:, 2], -1e-12), np.inf)  # the ground z = 0
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    front = np.einsum("rk,tk->rt", d, np.cross(e1, e2)) < 0
    p = np.cross(d[:, None, :], e2[None])
    det = np.einsum("tk,rtk->rt", e1, p)
    ok = front & (np.abs(det) > 1e-12)
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = o - tri[:, 0]
    a = np.einsum("tk,rtk->rt", s, p) * inv
    q = np.cross(s, e1)
    b = np.einsum("rk,tk->rt", d, q) * inv
    t = np.einsum("tk,tk->t", e2, q)[None] * inv
    hit = ok & (a >= 0) & (b >= 0) & (a + b <= 1) & (t > 1e-6)
    return np.minimum(best, np.where(hit, t, np.inf).min(axis=1))


def interior_pixels(depth: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``(v, u)`` of ``n`` pixels of ``depth`` (drawn with seed 1, off the border) whose 3 x 3 neighbourhood
    agrees within 2 % (no silhouette edge); ``inf`` counts as 10 km."""
    z = np.where(np.isfinite(depth), depth, 1e4).astype(np.float32)
    flat = (cv2.dilate(z, np.ones((3, 3))) - cv2.erode(z, np.ones((3, 3)))) < 0.02 * z
    rows, cols = np.nonzero(flat[1:-1, 1:-1])
    pick = np.random.default_rng(1).choice(len(rows), size=n, replace=False)
    return rows[pick] + 1, cols[pick] + 1
