"""``parksim dagger``: fine-tune a planner on its own states, labelled by the expert (DAgger).

    parksim dagger --checkpoint CKPT --data DIR --out RUN [--lot L] [--visual NAME] [--rounds R] [--tasks-per-round N]
                   [--beta B0[,DECAY]] [--epochs-per-round E] [--lr LR] [--max-steps N] [--max-time S]
                   [--probe 0,5,H3:16] [--workers W] [--procs P] [--onpolicy-repeat K] [--rest-labels] [--committed-labels]
                   [--follower NAME|FILE] [--follower-set KEY=VALUE ...] [--cache DIR] [--seed S] [--resume] [--quiet]

See :mod:`model.dagger.loop`. Prints the per-round table (also in ``RUN/rounds.json``). Registered
through the ``parksim.commands`` entry point ``dagger = "model.dagger.cli:register"``.
"""

from __future__ import annotations

from model.closed_loop.cli import add_follower_args, resolve_follower
from parksim.cli_args import add_lot_arg, add_quiet_arg, add_visual_arg, add_workers_arg, resolve_workers
from parksim.errors import UserError, check_out_dir


def parse_beta(text: str) -> tuple[float, float]:
    """``"0.5"`` or ``"0.5,0.5"`` -> (beta0, decay); the decay defaults to 0.5."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) not in (1, 2):
        raise UserError(f"--beta {text!r}: write B0 or B0,DECAY (e.g. 0.5,0.5)")
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise UserError(f"--beta {text!r}: not numbers") from None
    return vals[0], vals[1] if len(vals) == 2 else 0.5


def register(subparsers) -> None:
    p = subparsers.add_parser("dagger", help="DAgger: drive the planner with the expert in the loop, label its "
                                             "states with the expert, fine-tune")
    p.add_argument("--checkpoint", required=True, help="the planner to start from (checkpoint_*.pt)")
    p.add_argument("--data", required=True, help="the dataset the planner was trained on (its episodes join "
                                                 "every round's fine-tuning)")
    p.add_argument("--out", required=True, help="run directory (round_<r>/, rounds.json, checkpoint_final.pt)")
    p.add_argument("--rounds", type=int, default=3, help="DAgger rounds (default 3)")
    p.add_argument("--tasks-per-round", type=int, default=16, help="on-policy episodes per round (default 16)")
    p.add_argument("--beta", default="0.5,0.5", help="B0[,DECAY]: the expert acts at a policy tick with "
                                                     "probability B0 * DECAY**round (default 0.5,0.5)")
    p.add_argument("--epochs-per-round", type=int, default=1, help="fine-tuning epochs per round (default 1)")
    p.add_argument("--lr", type=float, help="peak learning rate of each round's fine-tuning (default: the "
                                            "checkpoint's training config's)")
    p.add_argument("--max-steps", type=int, help="stop each round's fine-tuning after this many optimiser steps")
    p.add_argument("--max-time", type=float, default=60.0, help="time limit of a rollout and a probe [s] "
                                                               "(default 60)")
    p.add_argument("--probe", default="0,5,H3:16", help="probe tasks SLOT[:SPAWN],... at seed 100 (default "
                                                        "0,5,H3:16)")
    add_workers_arg(p, "rollout (collection) worker processes",
                    ray="the collection rollouts and probes run there; --out must then be storage every node sees")
    add_lot_arg(p)
    add_visual_arg(p)
    p.add_argument("--slots", default=None, help="training slots the collection tasks are drawn from: "
                   "K, K-L or a comma list of them (default: all the lot's target slots, 0-15 in the default lot; "
                   "e.g. 8-15 for row 2)")
    p.add_argument("--cache", help="preprocessed-shard cache directory (default: DATA/.model_cache)")
    p.add_argument("--seed", type=int, default=0, help="run seed: tasks, scene seeds and mixing draws (default 0)")
    add_follower_args(p, default="dagger")
    p.add_argument("--anneal", action="store_true",
                   help="each round's fine-tuning anneals its learning rate over the steps it takes (--max-steps "
                        "or every epoch); off by default: the schedule spans every epoch, and a round stopped by "
                        "--max-steps ends part-way down it")
    p.add_argument("--procs", type=int, default=1,
                   help="fine-tuning processes: DDP over local CPU processes, as `parksim train --procs` (default "
                        "1: in this process); the rollouts and the fine-tuning take turns, so --workers 2 --procs 2 "
                        "keeps both cores of a 2-core machine busy throughout")
    p.add_argument("--onpolicy-repeat", type=int, default=1, metavar="K",
                   help="each on-policy episode counts K times in the fine-tunings (default 1: once, as a dataset "
                        "episode); the collections are a few dozen episodes beside the dataset's hundreds")
    p.add_argument("--rest-labels", action="store_true",
                   help="label every state with the expert starting at rest; by default a moving car's label is "
                        "the expert driving on from its speed, steer and gear")
    p.add_argument("--committed-labels", action="store_true",
                   help="label with one expert episode kept while the car stays on it (a new one once it is 0.25 m "
                        "/ 5 deg off or stands at its end off the goal, as the oracle), not a new one from every "
                        "state: the expert replanned at every tick rocks in front of the slot (oracle:memoryless=1)")
    p.add_argument("--resume", action="store_true",
                   help="continue the run in --out (the same settings; --rounds may be raised to add rounds to a "
                        "finished run)")
    add_quiet_arg(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from model.dagger.config import DaggerConfig, lot_train_slots, parse_probe, parse_slots
    from model.dagger.loop import format_table, run_dagger

    check_out_dir(args.out, "--out")
    if args.cache:
        check_out_dir(args.cache, "--cache")
    b0, decay = parse_beta(args.beta)
    cfg = DaggerConfig(rounds=args.rounds, tasks_per_round=args.tasks_per_round, beta0=b0, beta_decay=decay,
                       epochs_per_round=args.epochs_per_round, max_steps=args.max_steps, seed=args.seed,
                       max_time=args.max_time, probe=parse_probe(args.probe), workers=resolve_workers(args.workers),
                       follower=resolve_follower(args), anneal=args.anneal,
                       slots=lot_train_slots(args.lot) if args.slots is None else parse_slots(args.slots), lot=args.lot,
                       visual=args.visual, procs=args.procs, lr=args.lr, onpolicy_repeat=args.onpolicy_repeat,
                       moving_labels=not args.rest_labels, committed_labels=args.committed_labels)
    try:
        res = run_dagger(args.checkpoint, args.data, args.out, cfg, resume=args.resume, cache_dir=args.cache,
                         progress=not args.quiet, ray=args.ray)
    finally:
        if args.ray:
            from datagen.generation.ray_backend import shutdown

            shutdown()
    ip = res.initial_probe or {}
    if ip.get("success") is not None:
        print(f"probe before DAgger: {ip['success']:.0%} of {ip['tasks']} tasks")
    print(format_table(res.rows))
    print(f"-> {res.final_checkpoint}")
    return 0
