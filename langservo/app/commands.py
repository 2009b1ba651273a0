"""`langservo app`: the web page to try segmentation, planning and simulated runs (Gradio, optional)."""

from __future__ import annotations

import argparse
import importlib.util
import signal
import sys
import threading


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("app", help="a local web page: segment images, plan instructions, run tasks",
                              description="Starts a Gradio page (pip install -e '.[app]'). Segment: saliency, "
                                          "masks, features and constraint errors for phrases on an image; Plan: "
                                          "the plan of an instruction; Run: a task in the simulator.")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=7860, help="port (default 7860)")
    p.add_argument("--max-upload-mb", type=float, default=10.0, help="largest upload accepted (default 10)")
    p.set_defaults(func=run_app)


def run_app(args: argparse.Namespace) -> int:
    if importlib.util.find_spec("gradio") is None:
        print("langservo app: error: the page needs Gradio: pip install -e '.[app]' (or `make app`)", file=sys.stderr)
        return 2
    if not 0 < args.port < 65536:
        print(f"langservo app: error: --port must be 1..65535, got {args.port}", file=sys.stderr)
        return 2
    from langservo.app import core
    from langservo.app.ui import build_app

    core.MAX_UPLOAD_MB = args.max_upload_mb
    demo = build_app()
    # Load the built-in model while the server starts, so that the first Segment click does not wait for it.
    threading.Thread(target=core.warm_up, name="langservo-warm-up", daemon=True).start()
    # SIGTERM (a service manager, a test's cleanup) exits like Ctrl-C, so the per-request folders are removed.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    print(f"langservo app: http://{args.host}:{args.port}/", flush=True)
    demo.queue(default_concurrency_limit=2).launch(
        server_name=args.host, server_port=args.port, max_file_size=int(args.max_upload_mb * 2**20),
        allowed_paths=[str(demo.workspace.root)], show_error=True, inbrowser=False)
    return 0
