"""The ``parksim`` command line.

Core commands (``lot``, ``task``, ``render``) live here; commands of the layers above the
simulator are discovered through the ``parksim.commands`` entry-point group (see
``docs/architecture.md``) so that this package never imports them by name.

Building the parser imports only argparse-level modules (``parksim.cli_args`` and each command's
``register``); every handler imports what it needs, so ``parksim --help`` starts at once.
"""

from __future__ import annotations

import argparse
import json
import sys
from importlib.metadata import entry_points
from typing import TYPE_CHECKING

from parksim.cli_args import add_task_args, add_visual_arg
from parksim.errors import UserError, check_out_file, writing
from parksim.render.cli import add_render_command

PLOT_FORMATS = (".png", ".jpg", ".jpeg", ".pdf", ".svg")  # what `lot` writes (through matplotlib)

if TYPE_CHECKING:
    from parksim.config import SimConfig


def scene_from_args(args, cfg: SimConfig | None = None):
    """Build the scene named by ``--lot/--slot/--spawn/--seed/--head-in/--visual`` (UserError when invalid)."""
    from parksim.tasks import task_scene

    return task_scene(args.slot, getattr(args, "spawn", 16), args.seed, getattr(args, "lot", None),
                      getattr(args, "head_in", None), cfg, getattr(args, "visual", None))


def _cmd_lot(args) -> int:
    check_out_file(args.out, "--out", PLOT_FORMATS)
    scene = scene_from_args(args)
    from parksim.viz import plot_lot

    with writing(args.out, "--out"):
        plot_lot(scene, args.out)
    print(f"wrote {args.out}")
    return 0


def _cmd_task(args) -> int:
    from parksim.tasks import require_valid, scenario_dict

    scene = scene_from_args(args)
    if not (args.export or args.export_mesh):
        raise UserError("nothing to do: give --export scenario.json and/or --export-mesh scene.glb")
    if args.export:
        check_out_file(args.export, "--export")
    if args.export_mesh:
        from parksim.render.cli import MESH_FORMATS

        check_out_file(args.export_mesh, "--export-mesh", MESH_FORMATS)
    require_valid(scene)
    if args.export:
        text = json.dumps(scenario_dict(scene), indent=1)
        with writing(args.export, "--export"), open(args.export, "w") as f:
            f.write(text)
        print(f"wrote {args.export}")
    if args.export_mesh:
        from parksim.render.cli import export_mesh

        export_mesh(scene, args.export_mesh, with_ego=args.with_ego)
        print(f"wrote {args.export_mesh}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="parksim", description="ParkSim: a CPU parking simulator and dataset generator.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser("lot", help="draw the lot from above with a slot's spawn grid")
    add_task_args(p)
    p.add_argument("--out", required=True, help=f"output image ({', '.join(PLOT_FORMATS)})")
    p.set_defaults(func=_cmd_lot)
    p = sub.add_parser("task", help="export a task's planning problem (JSON) or 3D scene (glTF)")
    add_task_args(p)
    add_visual_arg(p)
    p.add_argument("--export", help="write the parksim.scenario/1 JSON here")
    p.add_argument("--export-mesh", help="write the scene mesh (map frame) as .glb here; the ego car is left out "
                                         "unless --with-ego")
    p.add_argument("--with-ego", action="store_true", help="with --export-mesh: include the ego car at its start pose")
    p.set_defaults(func=_cmd_task)
    add_render_command(sub)
    for ep in sorted(entry_points(group="parksim.commands"), key=lambda e: e.name):
        ep.load()(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_usage(sys.stderr)
        print("parksim: error: choose a command (`parksim --help` lists them)", file=sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except UserError as e:
        print(f"parksim: error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into e.g. `head`: not an error of ours
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print("parksim: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
