"""``langservo datagen``: render the simulated referring dataset."""

from __future__ import annotations

import argparse
import json
import sys
import time


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "datagen", help="render a simulated referring-segmentation dataset (shards + index.json)",
        description="Random simulator scenes with ground-truth masks of objects and parts, phrases from the "
                    "catalogue, negatives; split train/val/test by scene. Re-running resumes.")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--n", type=int, default=3000, help="number of images (one per scene)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--image-size", type=int, default=160, help="square image side in px")
    p.add_argument("--shard-size", type=int, default=100, help="images per shard")
    p.add_argument("--fractions", default="0.8,0.1,0.1", help="train,val,test shares of the scenes")
    p.add_argument("--task-fraction", type=float, default=0.4, help="share of scenes laid out as suite tasks")
    p.add_argument("--held-fraction", type=float, default=0.0,
                   help="share of scenes seen in a place stage (carried object in the hand, near its container)")
    p.add_argument("--approach-fraction", type=float, default=0.0,
                   help="share of the suite-task scenes seen part of the way along the grasp approach")
    p.add_argument("--tasks", default=None,
                   help="suite row ids that task and held scenes are laid out as, comma separated (default all)")
    p.add_argument("--objects", default=None,
                   help="catalogue objects that random scenes and task-scene distractors are drawn from, comma "
                        "separated (default every distractor object), e.g. look-alikes to show together")
    p.add_argument("--task-distractors", default="0,2", help="min,max distractors per task scene")
    p.add_argument("--table-color-fraction", type=float, default=0.0,
                   help="share of scenes with a random table colour (varied backgrounds)")
    p.add_argument("--workers", type=int, default=1, help="rendering processes")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(func=_datagen)


def _datagen(args: argparse.Namespace) -> int:
    from langservo.data.simulated import DatagenConfig, generate

    try:
        fractions = tuple(float(x) for x in args.fractions.split(","))
        tasks = None if args.tasks is None else tuple(t.strip() for t in args.tasks.split(",") if t.strip())
        objects = None if args.objects is None else tuple(o.strip() for o in args.objects.split(",") if o.strip())
        task_distractors = tuple(int(x) for x in args.task_distractors.split(","))
        if len(task_distractors) != 2:
            raise ValueError(f"--task-distractors must be min,max, got {args.task_distractors!r}")
        cfg = DatagenConfig(n=args.n, seed=args.seed, image_size=args.image_size, shard_size=args.shard_size,
                            fractions=fractions, task_fraction=args.task_fraction,
                            held_fraction=args.held_fraction,
                            approach_fraction=args.approach_fraction,
                            tasks=tasks, objects=objects,
                            task_distractors=task_distractors,
                            table_color_fraction=args.table_color_fraction)  # type: ignore[arg-type]
    except ValueError as exc:
        print(f"datagen: {exc}", file=sys.stderr)
        return 2
    t0 = time.time()
    try:
        index = generate(args.out, cfg, workers=args.workers, progress=not args.no_progress)
    except ValueError as exc:
        print(f"datagen: {exc}", file=sys.stderr)
        return 2
    dt = time.time() - t0
    summary = {"out": args.out, "seconds": round(dt, 2),
               "splits": {k: {"images": v["images"], **v["referents"]} for k, v in index["splits"].items()},
               "vocabulary": len(index["vocabulary"])}
    if args.json:
        print(json.dumps(summary))
    else:
        for k, v in summary["splits"].items():
            print(f"{k:5s}: {v['images']} images, {v.get('object', 0)} object and {v.get('part', 0)} part referents")
        print(f"written to {args.out} in {dt:.1f} s")
    return 0
