"""Command-line pieces of the renderer, called by ``parksim.cli``:

* :func:`add_render_command` adds ``parksim render --slot K --spawn J --seed S --out views.png``;
* :func:`export_mesh` writes a scene's mesh (map frame) for ``parksim task ... --export-mesh``.
"""

from __future__ import annotations

import argparse
import math
import sys

from parksim.cli_args import add_task_args, add_visual_arg
from parksim.errors import UserError, check_out_file, finite_float, writing

MESH_FORMATS = (".glb", ".gltf", ".obj", ".ply", ".stl", ".off")
IMAGE_FORMATS = (".png", ".jpg", ".jpeg")


def export_mesh(scene, path: str, with_ego: bool = False) -> None:
    """Write ``scene``'s 3D scene in ``map`` (metres, z up) to ``path`` (.glb, .gltf, .obj, .ply,
    .stl, .off): the lot and the parked cars, plus the ego car at its start pose only with
    ``with_ego`` (left out by default: it would stand in the way of any depth check along the
    route). glTF viewers assume y up: the lot lies on its side. A lot other than the default carries
    its layout (the ``LotConfig`` as a dict) in the glTF scene's ``extras`` as ``parksim_lot``."""
    from parksim.config import LotConfig
    from parksim.render.scene_mesh import build_scene_mesh

    check_out_file(path, "mesh file", MESH_FORMATS)
    mesh = build_scene_mesh(scene)
    s = scene.start
    tm = mesh.to_trimesh_scene(ego_pose=(s.x, s.y, s.yaw) if with_ego else None)
    if scene.lot.config != LotConfig():  # as in the scenario file: no record means the default lot
        tm.metadata["parksim_lot"] = scene.lot.config.to_dict()
    with writing(path, "mesh file"):
        tm.export(path)


def _parse_pose(text: str):
    try:
        x, y, yaw = (float(v) for v in text.split(","))
    except ValueError:
        raise UserError(f"--pose {text!r}: give x,y,yaw_deg (metres, metres, degrees) of the rear axle in map") from None
    if not all(math.isfinite(v) for v in (x, y, yaw)):
        raise UserError(f"--pose {text!r}: x, y and yaw_deg must be finite numbers")
    return x, y, math.radians(yaw)


def _cmd_render(args) -> int:
    from parksim.render.bev import bev_image, bev_raster
    from parksim.render.gl import Renderer, RendererUnavailable
    from parksim.render.mosaic import mosaic, write_rgb
    from parksim.tasks import task_scene

    check_out_file(args.out, "output image", IMAGE_FORMATS)
    max_depth = finite_float(args.max_depth, "--max-depth", positive=True)
    scene = task_scene(args.slot, args.spawn, args.seed, args.lot, args.head_in, visual=args.visual)
    if args.pose:
        pose = _parse_pose(args.pose)
    else:
        if scene.spawn_issue:
            print(f"parksim: warning: this spawn is unusable for a task ({scene.spawn_issue}); rendering it anyway",
                  file=sys.stderr)
        s = scene.start
        pose = (s.x, s.y, s.yaw)
    try:
        renderer = Renderer(scene)
    except RendererUnavailable as e:
        raise UserError(str(e)) from e
    with renderer:
        views = renderer.render(pose)
    t = scene.task
    lot = ("" if scene.lot.name == "town04_opt" else f"lot {scene.lot.name}  ") + (
        "" if args.visual == "plain" else f"look {args.visual}  ")
    title = (f"{lot}slot {t.slot} ({scene.slot.name})  spawn {t.spawn}  seed {t.seed}  ego rear axle "
             f"x={pose[0]:.2f} m  y={pose[1]:.2f} m  yaw={math.degrees(pose[2]):.1f} deg")
    bev = bev_image(bev_raster(scene, pose)) if args.bev else None
    if not write_rgb(args.out, mosaic(views, max_depth=max_depth, bev_rgb=bev, title=title)):
        raise UserError(f"could not write {args.out}")
    print(f"wrote {args.out}")
    return 0


def add_render_command(subparsers) -> argparse.ArgumentParser:
    """Add ``render`` to the ``parksim`` sub-command parsers; returns the new parser."""
    p = subparsers.add_parser("render", help="render the four camera views of a task's start (RGB + depth mosaic)")
    add_task_args(p, head_in_help="the task parks head-in (changes only the goal)")
    add_visual_arg(p)
    p.add_argument("--out", required=True, help="output image (.png or .jpg)")
    p.add_argument("--pose", help="render from this rear-axle pose instead of the start: x,y,yaw_deg in map")
    p.add_argument("--bev", action="store_true", help="add the ground-truth BEV raster beside the mosaic")
    p.add_argument("--max-depth", type=float, default=30.0, help="far end of the depth colour map, m (default 30)")
    p.set_defaults(func=_cmd_render)
    return p
