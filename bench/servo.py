"""Control rate of the full servo loop with CLIPU2Net perception, fp32 vs bf16.

One iteration = physics (robot.command_velocity for dt s: IK sub-steps + physics steps) + render
(eye-in-hand RGB) + perception (CLIPU2Net saliency for the stage's prompt) + features and
constraint errors (PCA, p2p + par) + control (damped least squares on the Broyden Jacobian and
its rank-1 update). Scene: suite task rg05 (banana) from a top-down start, the camera at the
default 336 px unless --image-size; the command is a small sinusoidal motion so the view changes.

The model is the built-in one (langservo/segmentation/builtin/) when it is installed, else a
random-weight compact CLIPU2Net of the default compact size (same compute, meaningless maps);
the output says which. Target: >= 5 Hz.

Torch runs with the pipeline's thread count (`frontends.default_threads()`, half the cores) and,
for comparison, torch's default; keys without a `_tN` suffix are the pipeline's setting.

    python bench/servo.py [--iters 30] [--image-size 336] [--model DIR] [--threads N ...] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np


def _random_compact_model(folder: Path):  # noqa: ANN202 - CLIPU2Net
    from langservo.segmentation import CLIPU2Net, CLIPU2NetConfig
    from langservo.segmentation.tokenizer import build_clip_tokenizer
    from langservo.suite import load_tasks

    corpus = [p for r in load_tasks() for p in (r.task_text, r.prompt_target, r.prompt_carried) if p]
    tok = build_clip_tokenizer(corpus, folder / "tokenizer", vocab_size=2048)
    cfg = CLIPU2NetConfig.compact(vocab_size=len(tok), tokenizer=str(folder / "tokenizer"))
    return CLIPU2Net.random_init(cfg, tokenizer=tok).eval()


def load_bench_model(model_dir: str | None) -> tuple[object, str]:
    """(model, description): --model DIR, else the built-in model, else a random compact one."""
    from langservo.segmentation import BuiltinModelMissingError, load_model

    if model_dir:
        return load_model(model_dir), f"checkpoint {model_dir}"
    try:
        return load_model(None), "built-in model"
    except BuiltinModelMissingError:
        tmp = Path(tempfile.mkdtemp(prefix="bench-servo-"))
        return _random_compact_model(tmp), "random compact CLIPU2Net (built-in model not installed yet)"


def run(model, dtype: str, image_size: int, iters: int, dt: float, seed: int) -> dict[str, float]:  # noqa: ANN001
    import torch

    from langservo.control import broyden_update, damped_pinv
    from langservo.geometry import ConstraintSpec, ObjectGripperInteraction
    from langservo.pipeline.environment import SimTaskEnvironment, make_sim_world
    from langservo.perception import ModelPerception
    from langservo.segmentation import SegmentationPredictor

    predictor = SegmentationPredictor(model, dtype=torch.bfloat16 if dtype == "bf16" else None)
    world = make_sim_world(image_size, seed)
    try:
        env = SimTaskEnvironment.reset(world, "rg05", seed, view="top")
        perception = ModelPerception(predictor, image_up=env.image_up)  # as the pipeline sets it up
        robot = world.robot
        specs = [ConstraintSpec("p2p"), ConstraintSpec("par")]
        inter = ObjectGripperInteraction(specs, image_size)
        J = np.array([[400.0, 0.0, 5.0], [0.0, 400.0, 5.0], [0.0, 0.0, 1.0]])
        perception.saliency(env.camera_image(), ["the banana"])  # warm-up: text cache, kernels
        parts = dict.fromkeys(("physics", "render", "perception", "features", "control"), 0.0)
        wall0 = time.perf_counter()
        e_prev = None
        for k in range(iters):
            v = np.zeros(robot.dof)
            v[0], v[1] = 0.02 * np.sin(0.4 * k), 0.02 * np.cos(0.4 * k)
            t = [time.perf_counter()]
            robot.command_velocity(v, dt)
            t.append(time.perf_counter())
            image = env.camera_image()
            t.append(time.perf_counter())
            S = perception.saliency(image, ["the banana"])[0]
            t.append(time.perf_counter())
            err = inter.errors(S)
            t.append(time.perf_counter())
            e = err.vector if err is not None else np.zeros(3)
            _ = -damped_pinv(J, 0.005) @ e
            if e_prev is not None:
                J = broyden_update(J, v[[0, 1, 3]] * dt, e - e_prev, 0.5)
            e_prev = e
            t.append(time.perf_counter())
            for name, a, b in zip(parts, t[:-1], t[1:]):
                parts[name] += b - a
        wall = time.perf_counter() - wall0
    finally:
        world.close()
    out = {"hz": iters / wall}
    out.update({f"ms_{k}": 1000 * v / iters for k, v in parts.items()})
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iters", type=int, default=30)
    ap.add_argument("--image-size", type=int, default=336)
    ap.add_argument("--dt", type=float, default=0.1, help="seconds of motion per control step")
    ap.add_argument("--model", metavar="DIR", help="checkpoint folder (default: built-in, else random compact)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, action="append",
                    help="torch CPU threads; repeat to compare (default: the pipeline's default, and torch's own)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.iters < 1 or args.dt <= 0:
        ap.error("--iters must be >= 1 and --dt > 0")
    import torch

    from langservo.pipeline.frontends import default_threads

    threads = args.threads or sorted({default_threads(), torch.get_num_threads()})
    model, which = load_bench_model(args.model)
    result: dict[str, object] = {"model": which, "model_image_size": model.config.image_size,
                                 "image_size": args.image_size, "iters": args.iters,
                                 "threads": threads, "pipeline_threads": default_threads()}
    # Interleave the settings so that a change of machine load hits all of them alike.
    for n in threads:
        torch.set_num_threads(n)
        for dtype in ("fp32", "bf16"):
            r = run(model, dtype, args.image_size, args.iters, args.dt, args.seed)
            suffix = f"{dtype}" if n == default_threads() else f"{dtype}_t{n}"
            for k, v in r.items():
                result[f"{k}_{suffix}"] = round(v, 2)
    result["bf16_speedup"] = round(float(result["hz_bf16"]) / float(result["hz_fp32"]), 2)
    result["target_hz"] = 5.0
    result["load_avg_1min"] = round(os.getloadavg()[0], 2)
    if args.json:
        print(json.dumps(result))
    else:
        print(f"model: {which} (input {model.config.image_size} px), camera {args.image_size} px")
        for key in [k[3:] for k in result if k.startswith("hz_")]:
            ms = ", ".join(f"{k} {result[f'ms_{k}_{key}']:.0f} ms" for k in
                           ("physics", "render", "perception", "features", "control"))
            print(f"{key} (threads {key.split('_t')[1] if '_t' in key else default_threads()}): "
                  f"{result[f'hz_{key}']:.1f} Hz ({ms})")
        print(f"bf16 / fp32: {result['bf16_speedup']:.2f}x; target >= 5 Hz; load avg {result['load_avg_1min']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
