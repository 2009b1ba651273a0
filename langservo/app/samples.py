"""Sample eye-in-hand frames for the web page, rendered once by the simulator and shipped as PNGs.

Regenerate with `python -m langservo.app.samples` (writes langservo/app/samples/*.png and
samples.json: each frame's scene, seed and the phrases that name things in it).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

SAMPLE_DIR = Path(__file__).resolve().parent / "samples"
INDEX = "samples.json"
SIZE = 256  # px: small files, still enough for the model (it resizes to its input size anyway)


@dataclass(frozen=True)
class Sample:
    """One shipped frame: its file, the suite scene it shows and phrases to try on it."""

    name: str
    scene: str
    seed: int
    view: str
    phrases: tuple[str, ...]

    @property
    def path(self) -> Path:
        return SAMPLE_DIR / f"{self.name}.png"


# Scenes with two phrases each (a carried object and its container, or a handle and its fixture).
_SCENES: tuple[tuple[str, str, int, str, tuple[str, ...]], ...] = (
    ("lemon_bowl", "pp02", 0, "top", ("the lemon", "the bowl")),
    ("apple_plate", "pp03", 1, "top", ("the apple", "the plate")),
    ("hammer", "rg28", 0, "top", ("the handle of the claw hammer",)),
    ("drawer", "po03", 0, "front", ("the drawer handle",)),
)


def samples() -> list[Sample]:
    """The shipped samples, from samples.json."""
    text = resources.files("langservo.app").joinpath("samples", INDEX).read_text(encoding="utf-8")
    return [Sample(d["name"], d["scene"], d["seed"], d["view"], tuple(d["phrases"])) for d in json.loads(text)]


def render_samples(out_dir: Path = SAMPLE_DIR) -> list[Path]:
    """Render each scene's first eye-in-hand frame at SIZE px into `out_dir` (PNG + samples.json)."""
    from PIL import Image

    from langservo.atomic import write_text_atomic
    from langservo.pipeline.environment import SimTaskEnvironment, make_sim_world

    out_dir.mkdir(parents=True, exist_ok=True)
    written, index = [], []
    for name, scene, seed, view, phrases in _SCENES:
        world = make_sim_world(SIZE, seed)
        try:
            rgb = SimTaskEnvironment.reset(world, scene, seed, view=view).camera_image()
        finally:
            world.close()
        path = out_dir / f"{name}.png"
        Image.fromarray(rgb).save(path, optimize=True)
        written.append(path)
        index.append({"name": name, "scene": scene, "seed": seed, "view": view, "phrases": list(phrases)})
    write_text_atomic(out_dir / INDEX, json.dumps(index, indent=1) + "\n")
    return written


if __name__ == "__main__":
    for p in render_samples():
        print(p, p.stat().st_size, "bytes")
