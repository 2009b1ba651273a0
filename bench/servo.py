"""Control rate of the full servo loop with CLIPU2Net perception, fp32 vs bf16.

One iteration = physics (robot.command_velocity for dt s: IK sub-steps + physics steps) + render
(eye-in-hand RGB) + perception (CLIPU2Net saliency for the stage's prompt) + features and
constraint errors (PCA, p2p + par) + control (damped least squares on the Broyden Jacobian and
its rank-1 update). Scene: suite task rg05 (banana) from a top-down start, the camera at the
default 336 px unless --image-size; the command is a small sinusoidal motion so the view changes.

The model is the built-in one (langservo/segmentation/builtin/) when it is installed, else a
random-weight compact CLIPU2Net of the default compact size (same compute, meaningless maps);
the output says which. Target: >= 5 Hz.

Torch runs with the pipeline's thread count (`perception_setup.default_threads()`, half the cores) and,
for comparison, torch's default; keys without a `_tN` suffix are the pipeline's setting.

With --background the model runs on a worker thread (`perception.background`: KLT tracking in the loop,
each result brought forward to the current frame), for the paper's full-size architecture (CLIP ViT-B/16 at
336 px + decoder, random weights: same compute as trained weights) and for the built-in model, each timed
against the synchronous loop in the same run. Threads from `perception_setup.split_threads`: the model gets all
cores but one, the loop (and its OpenCV) one. Targets: >= 10 Hz with the paper's model, >= 20 Hz with the
built-in one. "perception" is then the loop's own share: tracking, compensation and handing frames over.
Random weights mark next to nothing, so with the paper's model each job runs the whole model and then hands
back the oracle's masks of its frame, for the tracker and the features to work on as they would.

    python bench/servo.py [--iters 30] [--image-size 336] [--model DIR] [--threads N ...] [--json]
    python bench/servo.py --background [--iters 200] [--sync-iters 3] [--json]   # 200: see a paper-model result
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
    from langservo.tasktable import load_tasks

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


def paper_model():  # noqa: ANN201 - CLIPU2Net
    """The paper's architecture at full size (CLIP ViT-B/16 at 336 px + decoder), random weights."""
    import copy

    from langservo.segmentation import CLIPU2Net, CLIPU2NetConfig, VIT_B16_CLIP_CONFIG
    from langservo.segmentation.tokenizer import build_clip_tokenizer

    import torch

    torch.manual_seed(0)  # the same random weights every run
    folder = Path(tempfile.mkdtemp(prefix="bench-servo-vitb-"))
    tok = build_clip_tokenizer(["the banana", "the yellow banana"], folder, vocab_size=1024)
    return CLIPU2Net(CLIPU2NetConfig(clip_config=copy.deepcopy(VIT_B16_CLIP_CONFIG)), tokenizer=tok).eval()


PARTS = ("physics", "render", "perception", "features", "control")


class ModelComputeOracleMaps:
    """The model's full computation on each frame, the oracle's masks of that frame as its maps: random weights
    mark next to nothing, and the tracker's work (and the features') depends on there being a region."""

    name = "model-compute+oracle-maps"

    def __init__(self, model_perception, env) -> None:  # noqa: ANN001
        self.model, self.env = model_perception, env

    def reset(self) -> None:
        self.model.reset()

    def job(self, image: np.ndarray, prompts):  # noqa: ANN001, ANN201
        compute = self.model.job(image, prompts)
        masks = np.stack([self.env.mask(p) for p in prompts]).astype(np.float32)  # this frame's, read now

        def run() -> np.ndarray:
            compute()
            return masks

        return run

    def saliency(self, image: np.ndarray, prompts) -> np.ndarray:  # noqa: ANN001
        return self.job(image, prompts)()


def run(model, dtype: str, image_size: int, iters: int, dt: float, seed: int,  # noqa: ANN001
        background: bool = False, oracle_maps: bool = False) -> dict[str, float]:
    """The loop's rate and time split; `background`: the model on a worker thread (its torch threads as set),
    KLT tracking in the loop (`perception.background`), so "perception" is the loop's tracking time;
    `oracle_maps`: the model's computation with the oracle's maps (`ModelComputeOracleMaps`)."""
    import torch

    from langservo.control import broyden_update, damped_pinv
    from langservo.geometry import ConstraintSpec, ObjectGripperInteraction
    from langservo.pipeline.environment import SimTaskEnvironment, make_sim_world
    from langservo.perception import ModelPerception
    from langservo.perception.background import BackgroundPerception
    from langservo.perception.latency import ThreadScheduler
    from langservo.segmentation import SegmentationPredictor

    predictor = SegmentationPredictor(model, dtype=torch.bfloat16 if dtype == "bf16" else None)
    world = make_sim_world(image_size, seed)
    perception = None
    try:
        env = SimTaskEnvironment.reset(world, "rg05", seed, view="top")
        perception = ModelPerception(predictor, image_up=env.image_up)  # as the pipeline sets it up
        if oracle_maps:
            perception = ModelComputeOracleMaps(perception, env)
        if background:
            perception = BackgroundPerception(perception, ThreadScheduler())
        robot = world.robot
        specs = [ConstraintSpec("p2p"), ConstraintSpec("par")]
        inter = ObjectGripperInteraction(specs, image_size)
        J = np.array([[400.0, 0.0, 5.0], [0.0, 400.0, 5.0], [0.0, 0.0, 1.0]])
        perception.saliency(env.camera_image(), ["the banana"])  # warm-up: text cache, kernels, first result
        parts = dict.fromkeys(PARTS, 0.0)
        wall0, cpu0 = time.perf_counter(), time.thread_time()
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
        wall, cpu = time.perf_counter() - wall0, time.thread_time() - cpu0
    finally:
        if background and perception is not None:
            perception.close()
        world.close()
    # hz_cpu: per second of the loop thread's own CPU time, i.e. the rate with a core to itself; on a loaded
    # machine the wall-clock hz mostly measures the wait for a core.
    out = {"hz": iters / wall, "hz_cpu": iters / max(cpu, 1e-9)}
    out.update({f"ms_{k}": 1000 * v / iters for k, v in parts.items()})
    if background:
        out.update(model_results(perception.stage_log()))
    return out


def model_results(log: dict) -> dict[str, float]:
    """How many model results reached the loop during the timed iterations and their latency (s)."""
    timed = [r for r in log["results"] if r["frames_compensated"] > 0]
    out: dict[str, float] = {"model_results": len(timed), "lost_frames": log["lost_frames"]}
    if timed:
        out["model_latency_s"] = float(np.median([r["latency_s"] for r in timed]))
        out["model_compute_s"] = float(np.median([r["compute_s"] for r in timed]))
        out["frames_compensated"] = float(np.median([r["frames_compensated"] for r in timed]))
    return out


def background_bench(args: argparse.Namespace) -> dict[str, object]:
    """The loop with the model in the background (the paper's ViT-B/16 and the built-in model), and the
    synchronous loop with each, interleaved in one run; torch threads for the model and OpenCV's for the loop
    from `perception_setup.split_threads`."""
    import cv2
    import torch

    from langservo.pipeline.perception_setup import split_threads

    model_threads, loop_threads = split_threads()
    torch.set_num_threads(model_threads)
    cv2.setNumThreads(loop_threads)
    builtin, which = load_bench_model(args.model)
    models = {"builtin": builtin, "paper": paper_model()}
    result: dict[str, object] = {"builtin_model": which,
                                 "paper_model": "CLIP ViT-B/16 @ 336 px + decoder, random weights (oracle maps)",
                                 "image_size": args.image_size, "iters": args.iters, "model_threads": model_threads,
                                 "loop_threads": loop_threads, "cores": os.cpu_count()}
    for name, model in models.items():
        random = name == "paper"  # random weights: the oracle's maps, the model's compute
        r = run(model, "fp32", args.image_size, args.iters, args.dt, args.seed, background=True, oracle_maps=random)
        result.update({f"{k}_{name}_bg": round(v, 3) for k, v in r.items()})
        # The synchronous loop: a frame per model result (few iterations for the slow paper model).
        n = args.iters if name == "builtin" else max(2, args.sync_iters)
        r = run(model, "fp32", args.image_size, n, args.dt, args.seed, oracle_maps=random)
        result.update({f"{k}_{name}_sync": round(v, 3) for k, v in r.items()})
        result[f"speedup_{name}"] = round(result[f"hz_{name}_bg"] / result[f"hz_{name}_sync"], 2)
    result["target_hz_paper_bg"], result["target_hz_builtin_bg"] = 10.0, 20.0
    return result


def print_background(result: dict[str, object]) -> None:
    print(f"background mode: model {result['model_threads']} torch thread(s), loop {result['loop_threads']} "
          f"OpenCV thread(s), {result['cores']} cores; load avg {result['load_avg_1min']}")
    for name, target in (("paper", 10.0), ("builtin", 20.0)):
        for mode in ("bg", "sync"):
            key = f"{name}_{mode}"
            split = ", ".join(f"{p if p != 'perception' or mode == 'sync' else 'tracking'} "
                              f"{result[f'ms_{p}_{key}']:.0f} ms" for p in PARTS)
            extra = ""
            if mode == "bg":
                lat = result.get(f"model_latency_s_{key}")
                extra = (f"; {result[f'model_results_{key}']} model results, latency "
                         f"{'n/a' if lat is None else f'{lat:.2f} s'}; target >= {target:.0f} Hz")
            print(f"{result[f'{name}_model']} [{mode}]: {result[f'hz_{key}']:.1f} Hz wall, "
                  f"{result[f'hz_cpu_{key}']:.1f} Hz per loop-thread CPU second ({split}){extra}")
        print(f"  background / synchronous loop rate: {result[f'speedup_{name}']:.1f}x")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iters", type=int, default=30)
    ap.add_argument("--image-size", type=int, default=336)
    ap.add_argument("--dt", type=float, default=0.1, help="seconds of motion per control step")
    ap.add_argument("--model", metavar="DIR", help="checkpoint folder (default: built-in, else random compact)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, action="append",
                    help="torch CPU threads; repeat to compare (default: the pipeline's default, and torch's own)")
    ap.add_argument("--background", action="store_true",
                    help="the model on a worker thread, KLT tracking in the loop: the paper's ViT-B/16 (random "
                         "weights) and the built-in model, each against the synchronous loop (target 10 / 20 Hz)")
    ap.add_argument("--sync-iters", type=int, default=3,
                    help="with --background: iterations of the synchronous loop with the slow paper model")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.iters < 1 or args.dt <= 0 or args.sync_iters < 1:
        ap.error("--iters and --sync-iters must be >= 1 and --dt > 0")
    if args.background:
        result = background_bench(args)
        result["load_avg_1min"] = round(os.getloadavg()[0], 2)
        if args.json:
            print(json.dumps(result))
        else:
            print_background(result)
        return 0
    import torch

    from langservo.pipeline.perception_setup import default_threads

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
