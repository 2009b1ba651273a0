"""``langservo eval``: score a CLIPU2Net on a dataset with the paper's protocol and table layout."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from langservo.atomic import write_json_atomic

DATASETS = ("phrasecut", "umd", "dis5k", "sim", "coco", "labelme")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "eval", help="evaluate a CLIPU2Net on PhraseCut, UMD+GT, DIS5K, the simulated dataset or your own "
                     "labelled photos (COCO, Labelme)",
        description="Prints the paper's table for the dataset (PhraseCut/sim/coco/labelme: mIoU, cIoU and the part "
                    "metrics; UMD+GT: MAE, S, wF, maxF; DIS5K: maxF, wF, MAE, S, maxE, HCE) and writes the metrics "
                    "as JSON.")
    p.add_argument("--model", default=None, help="checkpoint folder, or 'paper' for the authors' released model "
                                                 "(default: the built-in model)")
    p.add_argument("--dataset", required=True, choices=DATASETS)
    p.add_argument("--root", required=True, help="dataset folder (coco: the images folder)")
    p.add_argument("--annotations", default=None, help="coco: the instances.json file")
    p.add_argument("--phrases", default=None, help="coco/labelme: a phrase file (category -> phrases, YAML/JSON)")
    p.add_argument("--labels", default=None, help="labelme: its --labels file (categories that give negatives)")
    p.add_argument("--split", default=None, help="split name (default: test; coco/labelme: all)")
    p.add_argument("--limit", type=int, default=None, help="evaluate at most this many tasks")
    p.add_argument("--threshold", type=float, default=0.5, help="binarisation threshold for IoU")
    p.add_argument("--device", default="cpu")
    p.add_argument("--fp32", action="store_true", help="run in fp32 instead of bf16 autocast")
    p.add_argument("--out", default=None, help="JSON file to write (default: eval_<dataset>_<split>.json in the "
                                               "current folder)")
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object instead of the table")
    p.add_argument("--progress", action="store_true", help="show a progress bar")
    p.set_defaults(func=_eval)


def _dataset(args: argparse.Namespace):
    from langservo.data.registry import DatasetSpec, build_dataset, evaluation_options

    own = args.dataset in ("coco", "labelme")
    if not own and (args.annotations or args.phrases or args.labels):
        raise ValueError("--annotations, --phrases and --labels are for --dataset coco / labelme")
    if args.dataset == "labelme" and args.annotations:
        raise ValueError("--annotations is for --dataset coco (a Labelme folder holds its own labels)")
    if args.dataset == "coco" and args.labels:
        raise ValueError("--labels is for --dataset labelme (COCO files list their categories)")
    options = {k: v for k, v in (("annotations", args.annotations), ("phrases", args.phrases),
                                 ("labels", args.labels)) if v}
    args.split = args.split or ("all" if own else "test")
    return build_dataset(DatasetSpec(name=args.dataset, root=args.root, split=args.split,
                                     options=evaluation_options(args.dataset, options)), negatives=False)


def _eval(args: argparse.Namespace) -> int:
    from langservo.evaluation.runner import evaluate_dataset, predictor_fn
    from langservo.evaluation.tables import format_table
    from langservo.segmentation import load_model

    try:
        dataset = _dataset(args)
    except (FileNotFoundError, ValueError) as exc:
        print(f"eval: {exc}", file=sys.stderr)
        return 2
    try:
        model = load_model(args.model, device=args.device)
    except (FileNotFoundError, OSError, ValueError) as exc:
        print(f"eval: cannot load the model: {exc}", file=sys.stderr)
        return 2
    name = Path(args.model).name if args.model else "built-in"
    report = evaluate_dataset(predictor_fn(model, args.device, bf16=not args.fp32), args.dataset, dataset, args.split,
                              threshold=args.threshold, limit=args.limit, progress=args.progress, model_name=name)
    data = report.to_dict()
    out = Path(args.out or f"eval_{args.dataset}_{args.split}.json")
    write_json_atomic(out, data)
    if args.json:
        print(json.dumps(data))
    else:
        print(format_table(args.dataset, report.metrics, model=f"CLIPU2Net ({name})"))
        print(f"{report.metrics.get('tasks', report.metrics.get('count'))} tasks; metrics written to {out}")
        if "data_sha256" in report.extra:  # compare with a model's metrics.json before comparing numbers
            print(f"data fingerprint (sha256 of the split's files): {report.extra['data_sha256']}")
    return 0
