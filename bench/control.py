"""Benchmark of the servo controllers on the robot-free free-flying camera plant.

Task: p2p + par on a random 3-D segment (midpoint to the image centre within 1 px, direction parallel
to the image vertical within sine 0.01). Random starts: target in view, up to 40 degrees in-image
rotation, up to 30% of the image off centre (see langservo.control.scenarios). The same starts are run
with UIBVS (clean, and with 1 px noise + 10% dropped frames), waypoint mode, and calibrated IBVS;
UIBVS also runs in joint space on a 3R planar arm with a downward camera (arm_* keys).

The classical four-point task (four_point key): a 6-DoF camera, four points of a 20 cm square at
50 cm, 336 px image with f = 300 px, eight pixel errors within 2 px, starts within +-5 cm and +-12 deg
per axis of the goal pose, with 0, 1 and 2 px Gaussian noise on every coordinate. Default UIBVSConfig,
the features kept in view (`ImageWindow`); `--four-point-baseline` also runs it as before noise
handling (noise=None, no window). "true_max_error_px" is the noise-free error where a run ended.

    python bench/control.py [--starts 200] [--seed 0] [--json] [--four-point-only] [--four-point-baseline]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from collections.abc import Callable

import numpy as np

from langservo.control import CalibratedIBVS, ImageWindow, ServoResult, UIBVS, UIBVSConfig, WaypointServo
from langservo.control.config import IBVSConfig, WaypointConfig
from langservo.control.plant import (
    FreeFlyingCameraPlant,
    point_errors_measure,
    segment_ibvs_measure,
    segment_measure,
)
from langservo.control.scenarios import (
    FourPointStartConfig,
    SegmentStartConfig,
    random_arm_plant,
    random_four_point_plant,
    random_segment_plant,
)

TOLERANCE = np.array([1.0, 1.0, 0.01])  # px, px, sine


def limit_violations(plant: FreeFlyingCameraPlant, max_velocity: float, max_step: float) -> int:
    """Commands exceeding the velocity limits (robot's and configured) or the per-command step limit."""
    vmax = np.minimum(plant.velocity_limits(), max_velocity)
    bad = 0
    for v, duration in plant.commands:
        step_ok = np.all(np.abs(v) * duration <= max_step + 1e-12)
        bad += int(not (np.all(np.abs(v) <= vmax + 1e-12) and step_ok))
    return bad


def run_starts(starts: int, seed: int, make: Callable[[FreeFlyingCameraPlant, SegmentStartConfig], ServoResult],
               noise_px: float = 0.0, drop_rate: float = 0.0) -> dict:
    scenario = SegmentStartConfig()
    results: list[ServoResult] = []
    violations = 0
    for i in range(starts):
        plant = random_segment_plant(np.random.default_rng(seed + i), scenario, noise_px=noise_px,
                                     drop_rate=drop_rate, noise_rng=np.random.default_rng(10_000 + seed + i))
        results.append(make(plant, scenario))
        violations += limit_violations(plant, 0.5, 0.04)
    converged = [r for r in results if r.converged]
    return {
        "rate": len(converged) / starts,
        "median_iterations": float(np.median([r.iterations for r in converged])) if converged else float("nan"),
        "failures": dict(Counter(str(r.reason) for r in results if not r.converged)),
        "limit_violations": violations,
        "median_exploration_moves": float(np.median([r.exploration_moves for r in results])),
    }


def run_arm_starts(starts: int, seed: int) -> dict:
    """UIBVS in joint space on the 3R planar arm (nonlinear J(q)), noise-free."""
    scenario = SegmentStartConfig()
    results = []
    for i in range(starts):
        plant = random_arm_plant(np.random.default_rng(seed + i), scenario)
        results.append(UIBVS(UIBVSConfig()).run(plant, segment_measure(plant, scenario.goal_point(plant.intrinsics)),
                                                TOLERANCE))
    converged = [r for r in results if r.converged]
    return {
        "rate": len(converged) / starts,
        "median_iterations": float(np.median([r.iterations for r in converged])) if converged else float("nan"),
        "failures": dict(Counter(str(r.reason) for r in results if not r.converged)),
    }


FOUR_POINT_TOLERANCE_PX = 2.0
FOUR_POINT_NOISE_PX = (0.0, 1.0, 2.0)


def _failure(result: ServoResult, plant: FreeFlyingCameraPlant) -> str:
    """The failure reason; a plain "target_lost" says what the plant saw (dropped, left_view, behind)."""
    reason = str(result.reason)
    return f"target_lost ({plant.last_miss})" if reason == "target_lost" else reason


def run_four_point(starts: int, seed: int, noise_px: float, config: UIBVSConfig, keep_in_view: bool) -> dict:
    """UIBVS on the four-point task from `starts` random starts; converged %, median steps, reasons."""
    scenario = FourPointStartConfig()
    goal = scenario.goal_pixels()
    tolerance = np.full(goal.size, FOUR_POINT_TOLERANCE_PX)
    window = ImageWindow.for_points(goal, scenario.image_size, scenario.image_size) if keep_in_view else None
    results, true_errors, failures = [], [], Counter()
    for i in range(starts):
        plant = random_four_point_plant(np.random.default_rng(seed + i), scenario, noise_px=noise_px,
                                        noise_rng=np.random.default_rng(20_000 + seed + i))
        result = UIBVS(config).run(plant, point_errors_measure(plant, goal), tolerance, view=window)
        results.append(result)
        if not result.converged:
            failures[_failure(result, plant)] += 1
            continue
        px = plant.true_projections()
        true_errors.append(float(np.max(np.abs(px.reshape(-1) - goal))) if px is not None else float("inf"))
    steps = [r.iterations for r in results if r.converged]
    return {
        "noise_px": noise_px,
        "rate": len(steps) / starts,
        "median_steps": float(np.median(steps)) if steps else float("nan"),
        "settled": sum(r.reason == "settled" for r in results),
        "failures": dict(failures),
        "true_max_error_px": {"median": float(np.median(true_errors)) if true_errors else float("nan"),
                              "max": float(np.max(true_errors)) if true_errors else float("nan")},
        "median_exploration_moves": float(np.median([r.exploration_moves for r in results])),
    }


def four_point_section(starts: int, seed: int, baseline: bool) -> dict:
    """The four-point task at each noise level; with `baseline`, also as before noise handling."""
    out = {"tolerance_px": FOUR_POINT_TOLERANCE_PX,
           "runs": [run_four_point(starts, seed, n, UIBVSConfig(), True) for n in FOUR_POINT_NOISE_PX]}
    if baseline:
        out["baseline"] = [run_four_point(starts, seed, n, UIBVSConfig(noise=None), False)
                           for n in FOUR_POINT_NOISE_PX]
    clean, one = out["runs"][0]["median_steps"], out["runs"][1]["median_steps"]
    out["steps_1px_over_clean"] = one / clean if clean == clean and clean > 0 else float("nan")
    return out


def print_four_point(section: dict) -> None:
    for name in ("runs", "baseline"):
        for run in section.get(name, []):
            label = "four-point" if name == "runs" else "4pt baseline"
            err = run["true_max_error_px"]
            print(f"{label} {run['noise_px']:.0f} px: {run['rate']:.1%} converged ({run['settled']} settled), median "
                  f"{run['median_steps']:.0f} steps, true error median {err['median']:.2f} / max {err['max']:.2f} px;"
                  f" failures {run['failures']}")
    print(f"four-point median steps 1 px / 0 px: {section['steps_1px_over_clean']:.2f}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--starts", type=int, default=200, help="number of random starts (default 200)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--four-point-only", action="store_true", help="run only the four-point task")
    parser.add_argument("--four-point-baseline", action="store_true",
                        help="also run the four-point task without noise handling and view keeping")
    args = parser.parse_args(argv)
    if args.starts < 1:
        parser.error("--starts must be >= 1")
    t0 = time.perf_counter()
    four = four_point_section(args.starts, args.seed, args.four_point_baseline)
    if args.four_point_only:
        four["seconds"] = round(time.perf_counter() - t0, 1)
        if args.json:
            print(json.dumps({"starts": args.starts, "four_point": four}))
        else:
            print_four_point(four)
        return 0

    def uibvs(plant, sc):
        return UIBVS(UIBVSConfig()).run(plant, segment_measure(plant, sc.goal_point(plant.intrinsics)), TOLERANCE)

    def waypoint(plant, sc):
        return WaypointServo(WaypointConfig()).run(plant, segment_measure(plant, sc.goal_point(plant.intrinsics)),
                                                   TOLERANCE)

    def ibvs(plant, sc):
        return CalibratedIBVS(IBVSConfig()).run(plant, segment_ibvs_measure(plant, sc.goal_point(plant.intrinsics)),
                                                TOLERANCE)

    clean = run_starts(args.starts, args.seed, uibvs)
    noisy = run_starts(args.starts, args.seed, uibvs, noise_px=1.0, drop_rate=0.1)
    way = run_starts(args.starts, args.seed, waypoint)
    base = run_starts(args.starts, args.seed, ibvs)
    arm = run_arm_starts(args.starts, args.seed)
    out = {
        "starts": args.starts,
        "convergence_rate": clean["rate"],
        "median_iterations": clean["median_iterations"],
        "convergence_rate_noisy": noisy["rate"],
        "median_iterations_noisy": noisy["median_iterations"],
        "waypoint_convergence_rate": way["rate"],
        "waypoint_median_iterations": way["median_iterations"],
        "ibvs_convergence_rate": base["rate"],
        "ibvs_median_iterations": base["median_iterations"],
        "arm_convergence_rate": arm["rate"],
        "arm_median_iterations": arm["median_iterations"],
        "uibvs_over_ibvs_iterations": clean["median_iterations"] / base["median_iterations"],
        "median_exploration_moves": clean["median_exploration_moves"],
        "failures": {"clean": clean["failures"], "noisy": noisy["failures"], "waypoint": way["failures"],
                     "ibvs": base["failures"], "arm": arm["failures"]},
        "limit_violations": clean["limit_violations"] + noisy["limit_violations"] + way["limit_violations"]
        + base["limit_violations"],
        "tolerance": {"p2p_px": 1.0, "par_sine": 0.01},
        "four_point": four,
        "seconds": round(time.perf_counter() - t0, 1),
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(f"starts: {out['starts']}  (p2p < 1 px, par < 0.01)")
        print(f"UIBVS clean   : {out['convergence_rate']:.1%} converged, "
              f"median {out['median_iterations']:.0f} iterations"
              f" (+{out['median_exploration_moves']:.0f} exploration moves)")
        print(f"UIBVS noisy   : {out['convergence_rate_noisy']:.1%} converged (1 px noise, 10% drops), "
              f"median {out['median_iterations_noisy']:.0f} iterations")
        print(f"waypoint      : {out['waypoint_convergence_rate']:.1%} converged, median "
              f"{out['waypoint_median_iterations']:.0f} waypoints")
        print(f"calibrated IBVS: {out['ibvs_convergence_rate']:.1%} converged, median "
              f"{out['ibvs_median_iterations']:.0f} iterations (UIBVS/IBVS = {out['uibvs_over_ibvs_iterations']:.2f})")
        print(f"planar arm    : {out['arm_convergence_rate']:.1%} converged (joint space), median "
              f"{out['arm_median_iterations']:.0f} iterations")
        print(f"failures: {out['failures']}")
        print_four_point(four)
        print(f"limit violations: {out['limit_violations']}   ({out['seconds']} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
