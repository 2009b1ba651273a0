"""Benchmark of one simulated control iteration at 224 px and 336 px.

Iteration = robot.command_velocity (Cartesian camera-frame velocity, `--dt` s of motion: IK
sub-steps + physics steps) + render (TinyRenderer, RGB + depth + link segmentation) + oracle
perception (ground-truth masks of the task's prompt). Scene: task rg01 (apple) with 2 distractors,
top-down start; the command is a small sinusoidal motion so the view keeps changing.

Reports wall-clock rates (what a run on this machine gets, shared CPUs included) and CPU-time
rates (process time; less sensitive to other processes on the machine), plus per-part times.

    python bench/sim.py [--iters 40] [--dt 0.1] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

from langservo.sim import SimConfig, SimWorld
from langservo.sim.tasks import reset_task


def run_size(size: int, iters: int, dt: float, seed: int) -> dict[str, float]:
    world = SimWorld(SimConfig(image_size=size, seed=seed))
    try:
        rng = np.random.default_rng(seed)
        scene = reset_task(world, "rg01", rng, view="top", distractors=2)
        robot = world.robot
        parts = {"command": 0.0, "render": 0.0, "mask": 0.0}
        cpu_parts = dict(parts)
        wall0, cpu0 = time.perf_counter(), time.process_time()
        for k in range(iters):
            v = np.zeros(robot.dof)
            v[0] = 0.02 * np.sin(0.3 * k)
            v[1] = 0.02 * np.cos(0.3 * k)
            stamps = [(time.perf_counter(), time.process_time())]
            robot.command_velocity(v, dt)
            stamps.append((time.perf_counter(), time.process_time()))
            obs = world.observe()
            stamps.append((time.perf_counter(), time.process_time()))
            mask = world.mask_for(scene.grasp_prompt, obs)
            stamps.append((time.perf_counter(), time.process_time()))
            assert mask.shape == (size, size)
            for name, (a, b) in zip(parts, zip(stamps[:-1], stamps[1:])):
                parts[name] += b[0] - a[0]
                cpu_parts[name] += b[1] - a[1]
        wall = time.perf_counter() - wall0
        cpu = time.process_time() - cpu0
    finally:
        world.close()
    out = {"hz": iters / wall, "cpu_hz": iters / cpu}
    out.update({f"ms_{k}": 1000 * v / iters for k, v in parts.items()})
    out.update({f"cpu_ms_{k}": 1000 * v / iters for k, v in cpu_parts.items()})
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iters", type=int, default=40)
    ap.add_argument("--dt", type=float, default=0.1, help="seconds of motion per command (controller dt)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.iters < 1 or args.dt <= 0:
        ap.error("--iters must be >= 1 and --dt > 0")
    result: dict[str, float | int | str] = {"iters": args.iters, "dt": args.dt}
    for size in (224, 336):
        r = run_size(size, args.iters, args.dt, args.seed)
        for k, v in r.items():
            result[f"{k}_{size}"] = round(v, 2)
    result["load_avg_1min"] = round(os.getloadavg()[0], 2)
    result["cpus"] = os.cpu_count() or 0
    if args.json:
        print(json.dumps(result))
    else:
        for size in (224, 336):
            print(f"{size} px: {result[f'hz_{size}']:.1f} Hz wall, {result[f'cpu_hz_{size}']:.1f} Hz CPU-time "
                  f"(command {result[f'ms_command_{size}']:.1f} ms, render {result[f'ms_render_{size}']:.1f} ms, "
                  f"mask {result[f'ms_mask_{size}']:.1f} ms wall)")
        print(f"targets: >= 15 Hz at 224 px, >= 8 Hz at 336 px; load average {result['load_avg_1min']} "
              f"on {result['cpus']} CPUs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
