"""CLI: `langservo weights list | fetch NAME | convert SRC --out DEST` (the paper's released weights)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    w = subparsers.add_parser("weights", help="released weights: list the cache, fetch the paper's, convert formats",
                              description="The cache folder is $LANGSERVO_WEIGHTS, else $LANGSERVO_HOME/weights, "
                                          "else ~/.cache/langservo/weights.")
    sub = w.add_subparsers(dest="weights_command", metavar="ACTION", required=True)
    ls = sub.add_parser("list", help="the named models' files: present or missing, with their sources")
    ls.set_defaults(func=run_list)
    f = sub.add_parser("fetch", help="download a named model's files into the cache (resumable, checksummed)")
    f.add_argument("name", help="named model (paper: OpenAI's ViT-B-16.pt + the authors' decoder checkpoint)")
    f.add_argument("--no-progress", action="store_true", help="no progress bar")
    f.set_defaults(func=run_fetch)
    c = sub.add_parser("convert", help="an authors' checkpoint -> our model folder, or a model folder -> their format",
                       description="SRC is an authors' checkpoint (.pt/.safetensors) or one of our model folders of "
                                   "the authors' architecture "
                                   "(e.g. trained with `langservo train` from --model paper).")
    c.add_argument("src", help="authors' checkpoint file, or a model folder")
    c.add_argument("--out", required=True,
                   help="destination: a folder (to ours) or a .pt/.safetensors file (to theirs)")
    c.add_argument("--clip", default=None,
                   help="CLIP weights when SRC holds none (ViT-B-16.pt, state_dict, HF folder/id)")
    c.add_argument("--to", choices=("ours", "authors"), default=None,
                   help="target format (default: authors when --out ends in .pt/.safetensors, else ours)")
    c.add_argument("--no-clip", action="store_true", help="leave CLIP's tensors out of the result (decoder only)")
    c.set_defaults(func=run_convert)


def run_list(args: argparse.Namespace) -> int:
    from .registry import MODELS, weights_dir

    folder = weights_dir()
    print(f"weights folder: {folder}  (set LANGSERVO_WEIGHTS to use another)")
    for name, files in MODELS.items():
        print(f"{name}:")
        for f in files:
            path = folder / f.name
            state = f"present ({path.stat().st_size / 1e6:.1f} MB)" if path.is_file() else "missing"
            if not path.is_file() and (folder / f"{f.name}.part").is_file():
                state = "partial download (fetch resumes it)"
            print(f"  {f.name:36s} {state}\n    {f.what}; {f.url}")
    return 0


def run_fetch(args: argparse.Namespace) -> int:
    import urllib.error

    from .download import ChecksumError, fetch
    from .registry import missing_message, model_files, weights_dir

    try:
        files = model_files(args.name)
    except ValueError as exc:
        print(f"langservo weights fetch: error: {exc}", file=sys.stderr)
        return 2
    folder = weights_dir()
    failed = []
    for f in files:
        try:
            print(fetch(f, folder, progress=not args.no_progress))
        except ChecksumError as exc:
            print(f"langservo weights fetch: error: {exc}", file=sys.stderr)
            return 1
        except (urllib.error.URLError, OSError) as exc:
            failed.append((f, exc))
    if failed:
        reasons = "; ".join(f"{f.name}: {getattr(e, 'reason', e)}" for f, e in failed)
        print(f"langservo weights fetch: error: {missing_message(args.name, [f for f, _ in failed], folder, reasons)}",
              file=sys.stderr)
        return 1
    return 0


def run_convert(args: argparse.Namespace) -> int:
    from langservo.segmentation.authors_io import convert

    to = args.to or ("authors" if Path(args.out).suffix in (".pt", ".pth", ".safetensors") else "ours")
    try:
        print(convert(args.src, args.out, to=to, clip=args.clip, include_clip=not args.no_clip))
    except (FileNotFoundError, ValueError, OSError) as exc:
        print(f"langservo weights convert: error: {exc}", file=sys.stderr)
        return 2
    return 0
