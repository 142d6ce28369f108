"""The dataset's sub-commands of ``parksim`` (entry-point group ``parksim.commands``)::

    generate = "datagen.generation.cli:register_generate"
    stats = "datagen.generation.cli:register_stats"
    replay = "datagen.generation.cli:register_replay"
"""

from __future__ import annotations

from pathlib import Path

from parksim.cli_args import add_lot_arg, add_quiet_arg, add_visual_arg, add_workers_arg
from parksim.errors import UserError

DEFAULT_TASKS = 8  # with no --tasks: a small set that finishes in about a minute on 2 cores
DEFAULT_OUT = "out/dataset"


def register_generate(subparsers) -> None:
    p = subparsers.add_parser(
        "generate", help="generate the filtered multi-shot parking dataset (MCAP episodes)",
        description="Simulate raw tasks, apply the paper's filter and quota, then record the chosen episodes "
                    "(four cameras, depth, chassis, labels) as MCAP files. Resumable: run it again on the same --out.")
    p.add_argument("--tasks", type=int, default=None,
                   help=f"episodes to keep (562 = the paper's set; default {DEFAULT_TASKS}, about a minute)")
    p.add_argument("--out", default=DEFAULT_OUT, help=f"output directory (default {DEFAULT_OUT})")
    p.add_argument("--seed", type=int, default=0, help="master seed of the raw-task draw (default 0)")
    add_workers_arg(p, "local simulation and recording worker processes", ray="--out must be storage every node sees")
    p.add_argument("--no-render", action="store_true", help="record without camera images and depth (fast)")
    add_lot_arg(p)
    p.add_argument("--lots", metavar="LIST|random:A-B",
                   help="mix layouts in one dataset: a comma list of --lot names, random:A-B standing for random:A .. "
                        "random:B (e.g. town04_opt,angled60,random:0-99); raw task i belongs to lot i mod L, the lots "
                        "taking turns (deterministic from --seed and the list)")
    p.add_argument("--record-hz", type=float, default=5.0, help="recording rate, Hz (default 5, the paper's)")
    add_visual_arg(p)
    add_quiet_arg(p)
    p.set_defaults(func=cmd_generate)


def cmd_generate(args) -> int:
    from datagen.generation.generate import GenerateOptions, generate

    tasks = DEFAULT_TASKS if args.tasks is None else args.tasks  # --tasks 0 is an error, not the default
    opts = GenerateOptions(tasks=tasks, out=Path(args.out), seed=args.seed, workers=args.workers,
                           render=not args.no_render, ray=args.ray, lots=generate_lots(args), record_hz=args.record_hz,
                           visual=args.visual, progress=not args.quiet)
    from parksim.errors import writing

    try:
        with writing(opts.out, "the generation in"):  # a full disk: one line, the rerun resumes
            rep = generate(opts)
    finally:
        if args.ray:
            from datagen.generation.ray_backend import shutdown

            shutdown()
    from datagen.dataset.filtering import format_table

    print(format_table(rep.selection))
    t = rep.seconds
    mb = rep.bytes / 2**20
    print(f"{rep.episodes} episodes in {opts.out / 'episodes'} ({rep.written} written now, {rep.kept} kept from before), "
          f"{rep.frames} frames, {mb:.1f} MiB ({mb / max(rep.episodes, 1):.2f} MiB per episode); "
          f"{rep.raw_simulated} raw tasks simulated; {t['total']:.1f} s (simulate {t['simulate']:.1f} s, "
          f"record {t['record']:.1f} s)")
    print(f"manifest: {opts.out / 'manifest.csv'}; stats: {opts.out / 'stats'}/")
    return 0


def generate_lots(args) -> tuple[str, ...]:
    """The layouts of ``--lot`` / ``--lots`` (empty: the default lot alone, ``town04_opt``)."""
    from parksim.layouts import lot_specs

    if args.lot is not None and args.lots is not None:
        raise UserError("--lot and --lots both name the layouts: give one of them")
    if args.lots is not None:
        names = lot_specs(args.lots)
        if len(set(names)) != len(names):
            raise UserError(f"--lots {args.lots!r}: a lot is named twice")
        return tuple(names)
    if args.lot is None or args.lot.strip() == "town04_opt":
        return ()  # the default lot: the same dataset as without the flag
    return tuple(lot_specs(args.lot))


def register_stats(subparsers) -> None:
    p = subparsers.add_parser("stats", help="print the filtering table of a generated dataset and write its plots")
    p.add_argument("dir", help="a directory written by `parksim generate`")
    p.add_argument("--json", action="store_true",
                   help="print only the table's numbers as one JSON object (the plots are still written)")
    p.set_defaults(func=_cmd_stats)


def _cmd_stats(args) -> int:
    from datagen.generation.stats import cmd_stats

    if not Path(args.dir).is_dir():
        raise UserError(f"no such directory: {args.dir}")
    return cmd_stats(args)


def register_replay(subparsers) -> None:
    p = subparsers.add_parser("replay", help="render an episode file as a video (camera mosaic + top-down view)")
    p.add_argument("episode", help="an episode .mcap file")
    p.add_argument("--out", help="output video (.mp4; default: <episode stem>.mp4 in the current directory)")
    p.add_argument("--frame", type=int, help="write only frame K as a still PNG")
    p.add_argument("--png", help="the still's file name (with --frame; default: <episode stem>_frame<K>.png in the "
                                 "current directory)")
    p.add_argument("--summary", action="store_true", help="print the episode's facts and exit")
    p.set_defaults(func=_cmd_replay)


def _cmd_replay(args) -> int:
    from datagen.dataset.replay import cmd_replay

    return cmd_replay(args)
