"""A referring-segmentation dataset rendered by the simulator (``langservo.sim``).

Each scene is a random set of catalogue objects and distractors seen by the eye-in-hand camera from a
random pose (top-down, frontal or oblique); the renderer's segmentation gives exact masks of every visible
object and part ("the spoon", "the handle of the spoon"), and phrases come from the catalogue (name,
colour + name, "the handle of the ..."). Negatives are catalogue phrases naming nothing in the scene.

On disk (``langservo datagen --out DIR``)::

    DIR/index.json                         format, image size, seed, splits -> shard list, vocabulary
    DIR/{split}/shard-NNNNN.npz            rgb (n, S, S, 3) uint8; masks (m, ceil(S*S/8)) uint8 (np.packbits)
    DIR/{split}/shard-NNNNN.json           per image: scene id, referents (phrases, kind, name, mask row,
                                           parent object row for parts), negatives, all scene phrases

Scenes are split train / val / test by scene index, so test scenes are never seen in training. Shard k of a
split holds a fixed range of scenes rendered from a generator seeded by (seed, scene), so generation is
resumable: finished shards (their .json is written last) are skipped, and the result does not depend on
how many worker processes rendered it.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np

from langservo.data.base import ReferringDataset, check_index
from langservo.data.sample import ReferringSample

FORMAT = "langservo.simrefer/1"
SPLITS: tuple[str, ...] = ("train", "val", "test")


# --- storage -------------------------------------------------------------------------------------

def pack_masks(masks: Sequence[np.ndarray], size: int) -> np.ndarray:
    """(m, S, S) bool -> (m, ceil(S*S/8)) uint8."""
    if not masks:
        return np.zeros((0, (size * size + 7) // 8), dtype=np.uint8)
    return np.packbits(np.stack([m.reshape(-1) for m in masks]).astype(bool), axis=1)


def unpack_mask(packed: np.ndarray, size: int) -> np.ndarray:
    """One packed row -> (S, S) bool."""
    return np.unpackbits(packed, count=size * size).astype(bool).reshape(size, size)


def _atomic_bytes(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as fh:
        write(fh)
    os.replace(tmp, path)


def write_shard(folder: Path, name: str, images: list[np.ndarray], masks: list[np.ndarray],
                records: list[dict[str, Any]], size: int) -> None:
    """Write one shard: the .npz first, the .json (which marks it complete) last."""
    folder.mkdir(parents=True, exist_ok=True)
    rgb = np.stack(images) if images else np.zeros((0, size, size, 3), np.uint8)
    _atomic_bytes(folder / f"{name}.npz", lambda fh: np.savez(fh, rgb=rgb, masks=pack_masks(masks, size)))
    text = json.dumps({"format": FORMAT, "image_size": size, "images": records})
    _atomic_bytes(folder / f"{name}.json", lambda fh: fh.write(text.encode()))


# --- generation ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class DatagenConfig:
    """n: images (one per scene); fractions: train/val/test shares of the scenes; shard_size: images per
    shard; negatives: negative phrases stored per image; min_pixels: smallest referent kept (px);
    n_objects: (min, max) catalogue objects per random scene; task_fraction: share of scenes laid out as a
    random suite task (see ``render_scene``); held_fraction: share of scenes seen during a place stage
    (an object-object suite task's carried object grasped, in the hand, over or near its container);
    approach_fraction: share of the suite-task scenes seen from part of the way along the grasp stage's
    approach instead of the start pose (see ``_approach_view``); tasks: the suite rows that task and
    held scenes are laid out as (None: all 46), e.g. to render more views of the rows a model fails on."""

    n: int = 3000
    seed: int = 0
    image_size: int = 160
    fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)
    shard_size: int = 100
    negatives: int = 2
    min_pixels: int = 12
    n_objects: tuple[int, int] = (2, 6)
    task_fraction: float = 0.4
    held_fraction: float = 0.0
    approach_fraction: float = 0.0
    tasks: tuple[str, ...] | None = None
    objects: tuple[str, ...] | None = None
    task_distractors: tuple[int, int] = (0, 2)
    table_color_fraction: float = 0.0

    def __post_init__(self) -> None:
        if self.tasks is not None:
            from langservo.tasktable import load_tasks

            known = [t.id for t in load_tasks()]
            unknown = [t for t in self.tasks if t not in known]
            if unknown or not self.tasks:
                raise ValueError(f"tasks must be suite row ids, got unknown {unknown or 'none'}; "
                                 f"known: {', '.join(known)}")
        if self.objects is not None:
            from langservo.sim.objects import catalogue

            known_objects = catalogue().names
            unknown_objects = [o for o in self.objects if o not in known_objects]
            if unknown_objects or not self.objects:
                raise ValueError(f"objects must be catalogue object names, got unknown {unknown_objects or 'none'}; "
                                 f"known: {', '.join(known_objects)}")
        lo, hi = self.task_distractors
        if not 0 <= lo <= hi:
            raise ValueError(f"task_distractors must be (min, max) with 0 <= min <= max, got {self.task_distractors}")
        for name in ("task_fraction", "held_fraction", "approach_fraction", "table_color_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.n < 1:
            raise ValueError(f"n must be >= 1, got {self.n}")
        if len(self.fractions) != 3 or abs(sum(self.fractions) - 1.0) > 1e-6 or min(self.fractions) < 0:
            raise ValueError(f"fractions must be three non-negative shares summing to 1, got {self.fractions}")
        if self.shard_size < 1:
            raise ValueError("shard_size must be >= 1")

    def split_ranges(self) -> dict[str, tuple[int, int]]:
        """Scene index range [a, b) of each split."""
        n_train = int(round(self.n * self.fractions[0]))
        n_val = int(round(self.n * self.fractions[1]))
        n_train = min(n_train, self.n)
        n_val = min(n_val, self.n - n_train)
        return {"train": (0, n_train), "val": (n_train, n_train + n_val), "test": (n_train + n_val, self.n)}

    def shards(self) -> list[tuple[str, int, int, int]]:
        """(split, shard number, first scene, end scene) for every shard."""
        out = []
        for split, (a, b) in self.split_ranges().items():
            for k, s in enumerate(range(a, b, self.shard_size)):
                out.append((split, k, s, min(b, s + self.shard_size)))
        return out


def shard_name(k: int) -> str:
    return f"shard-{k:05d}"


def _reset_task(world: Any, task: str, rng: np.random.Generator, cfg: DatagenConfig) -> Any:
    """``reset_task`` with the config's distractors (the defaults are ``reset_task``'s own, so older
    datasets re-render the same scenes)."""
    from langservo.sim.tasks import reset_task

    return reset_task(world, task, rng, distractors=cfg.task_distractors, distractor_names=cfg.objects)


def render_scene(world: Any, scene: int, cfg: DatagenConfig, vocabulary: Sequence[str],
                 task_ids: Sequence[str] = (), held_task_ids: Sequence[str] = ()
                 ) -> tuple[np.ndarray, list[np.ndarray], dict[str, Any]]:
    """One scene -> (rgb, masks, record). The scene's randomness comes from (seed, scene) only.

    A share ``cfg.held_fraction`` of scenes shows a place stage (``held_task_ids``: object-object rows; see
    ``_hold_and_view``); a share ``cfg.task_fraction`` of the rest is laid out like a suite task
    (``langservo.sim.tasks.reset_task``: its target, container and distractors, top-down or frontal start
    pose), so that the closet, drawer and the suite's viewpoints are covered; the rest are random scenes
    (``langservo.sim.random_scenes.reset_random_scene``)."""
    rng = np.random.default_rng([cfg.seed, scene])
    task = None
    held = False
    approach: float | None = None
    if held_task_ids and cfg.held_fraction > 0 and rng.random() < cfg.held_fraction:
        task = held_task_ids[int(rng.integers(len(held_task_ids)))]
        held = _hold_and_view(world, _reset_task(world, task, rng, cfg), rng)
    elif task_ids and rng.random() < cfg.task_fraction:
        task = task_ids[int(rng.integers(len(task_ids)))]
        layout = _reset_task(world, task, rng, cfg)
        # Drawn only when asked for, so that datasets made without approach views keep their scenes.
        if cfg.approach_fraction > 0 and rng.random() < cfg.approach_fraction:
            approach = _approach_view(world, layout, rng)
    else:
        from langservo.sim.random_scenes import reset_random_scene

        reset_random_scene(world, rng, n_objects=cfg.n_objects, names=cfg.objects)
    table: list[float] | None = None
    if cfg.table_color_fraction > 0:  # drawn only when asked for: datasets made without it keep their scenes
        if rng.random() < cfg.table_color_fraction:
            table = [round(float(c), 3) for c in rng.uniform(0.1, 1.0, 3)]
        world.set_table_color(table)
    obs = world.observe()
    refs = world.referents(obs, min_pixels=cfg.min_pixels)
    masks = [r.mask for r in refs]
    objects = [i for i, r in enumerate(refs) if r.kind == "object"]
    scene_phrases = sorted(world.phrase_index())
    banned = set(scene_phrases)
    pool = [p for p in vocabulary if p not in banned]
    picks = rng.choice(len(pool), size=min(cfg.negatives, len(pool)), replace=False) if pool else []
    negs = [pool[int(i)] for i in picks]
    referents = []
    for i, r in enumerate(refs):
        parent = -1
        if r.kind == "part":  # the whole object whose mask contains the part (for part-vs-object scores)
            n = int(r.mask.sum())
            for j in objects:
                if int((masks[j] & r.mask).sum()) == n:
                    parent = j
                    break
        referents.append({"phrase": r.phrase, "phrases": list(r.phrases), "kind": r.kind, "name": r.name,
                          "mask": i, "parent": parent, "pixels": int(r.mask.sum())})
    record = {"scene": scene, "task": task, "held": held, "referents": referents, "negatives": negs,
              "scene_phrases": scene_phrases}
    if approach is not None:
        record["approach"] = round(approach, 3)
    if table is not None:
        record["table_color"] = table
    return obs.rgb, masks, record


def _hold_and_view(world: Any, scene: Any, rng: np.random.Generator) -> bool:
    """Put ``scene`` (an object-object task) in a place-stage state: the carried object grasped by the
    scripted ground-truth grasp, the hand at the place stage's viewing pose, then moved sideways a random
    share (0-110 %) of the way that puts the carried object over the container, as the place-stage servo
    does. The model must find the container next to, behind and around the object in the hand there, a
    view the grasp-stage scenes never show. Returns whether the object is held (a failed scripted grasp
    leaves an ordinary task scene)."""
    from langservo.sim.pose import Pose
    from langservo.sim.scripted import align_gripper

    align_gripper(world, scene.carried)
    if not scene.grasp().ok or not scene.view_place_target(rng):
        return world.robot.holding() is not None
    robot = world.robot
    lo, hi = _aabb_xy(world, scene.target.body)
    clo, chi = _aabb_xy(world, scene.carried.body)
    shift = (lo + hi) / 2 - (clo + chi) / 2
    frac = float(rng.uniform(0.0, 1.1))
    jitter = rng.normal(0.0, 0.01, size=2)
    hand = robot.hand_pose()
    goal = hand.t + np.array([*(frac * shift + jitter), 0.0])
    # Slowly (<= 0.15 m/s), as the place-stage servo moves: a fast move would throw contents out.
    robot.move_hand_to(Pose(hand.R, goal), duration=max(0.3, float(np.linalg.norm(goal - hand.t)) / 0.15))
    world.step_time(0.2)
    return robot.holding() is not None


def _approach_view(world: Any, scene: Any, rng: np.random.Generator) -> float:
    """Move the hand of a fresh task ``scene`` a random share (40-100 %) of the way from its start pose
    to where a converged grasp-stage servo would put it (the scripted ``align_gripper``: the grasp target
    on the gripper point's ray, fingers across its long axis for parts, at a depth between the start's
    and 10 cm past the gripper point), in a straight line with the rotation slerped, as the servo moves
    the camera. The servo sees such views on its way in - the target large, near the bottom of the image
    and partly behind the fingers - and the start poses never show them. Returns the share moved."""
    import pybullet as pb
    from scipy.spatial.transform import Rotation, Slerp

    from langservo.sim.pose import Pose
    from langservo.sim.scripted import align_gripper

    robot = world.robot
    q0 = robot.joint_positions()
    start = robot.hand_pose()
    obj = scene.grasp_object
    part = scene.target_part.name if scene.target_part is not None and scene.carried is None else None
    lo, hi = pb.getAABB(obj.body, -1, physicsClientId=world.client)
    # the camera is about 15 cm behind the gripper point: a standoff of (distance - 0.15) keeps the depth
    start_dist = float(np.linalg.norm(robot.camera_pose().t - (np.asarray(lo) + np.asarray(hi)) / 2))
    standoff = float(rng.uniform(0.1, max(0.1, start_dist - 0.15)))
    align_gripper(world, obj, part, standoff=standoff, across_long_axis=part is not None or rng.random() < 0.5)
    goal = robot.hand_pose()
    share = float(rng.uniform(0.4, 1.0))
    turn = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([start.R, goal.R])))([share]).as_matrix()[0]
    robot.reset_joints(q0)  # IK from the start joints keeps the arm on the start's branch
    robot.solve_ik(Pose(turn, start.t + share * (goal.t - start.t)), iterations=10)
    return share


def _aabb_xy(world: Any, body: int) -> tuple[np.ndarray, np.ndarray]:
    import pybullet as pb

    lo, hi = pb.getAABB(body, -1, physicsClientId=world.client)
    return np.asarray(lo[:2], float), np.asarray(hi[:2], float)


def _render_shard(args: tuple[str, int, int, int, DatagenConfig, str, list[str]]) -> tuple[str, int, int]:
    split, k, a, b, cfg, out, vocabulary = args
    from langservo.sim.config import SimConfig
    from langservo.sim.world import SimWorld
    from langservo.tasktable import load_tasks

    tasks = [t for t in load_tasks() if cfg.tasks is None or t.id in cfg.tasks]
    task_ids = [t.id for t in tasks]
    held_ids = [t.id for t in tasks if t.prompt_carried]
    images, masks, records = [], [], []
    with SimWorld(SimConfig(image_size=cfg.image_size, seed=cfg.seed)) as world:
        for scene in range(a, b):
            rgb, ms, rec = render_scene(world, scene, cfg, vocabulary, task_ids, held_ids)
            offset = len(masks)
            for r in rec["referents"]:
                r["mask"] += offset
                if r["parent"] >= 0:
                    r["parent"] += offset
            images.append(rgb)
            masks.extend(ms)
            records.append(rec)
    write_shard(Path(out) / split, shard_name(k), images, masks, records, cfg.image_size)
    return split, k, b - a


def catalogue_vocabulary() -> list[str]:
    """Every phrase of the simulator's object catalogue, sorted (negatives are drawn from it)."""
    from langservo.sim.objects import catalogue

    return sorted(catalogue().all_phrases())


def generate(out: str | Path, cfg: DatagenConfig, workers: int = 1, progress: bool = True) -> dict[str, Any]:
    """Render the dataset into ``out`` (resuming: finished shards are kept) and write ``index.json``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    index_path = out / "index.json"
    if index_path.is_file():
        old = json.loads(index_path.read_text()).get("config")
        if old:
            # Settings added later (held_fraction) count at their defaults for datasets made before them.
            old = {**_config_dict(DatagenConfig(n=cfg.n)), **old}
        if old and old != _config_dict(cfg):
            raise ValueError(f"{out} holds a dataset generated with other settings {old}; "
                             "use another --out or the same settings")
    # Record the settings before rendering so that a resumed run with other settings is refused.
    _atomic_bytes(index_path, lambda fh: fh.write(json.dumps(
        {"format": FORMAT, "config": _config_dict(cfg), "complete": False}, indent=2).encode()))
    vocabulary = catalogue_vocabulary()
    todo = [(s, k, a, b, cfg, str(out), vocabulary) for s, k, a, b in cfg.shards()
            if not (out / s / f"{shard_name(k)}.json").is_file()]
    from tqdm import tqdm

    bar = tqdm(total=cfg.n, initial=cfg.n - sum(b - a for _, _, a, b, *_ in todo), unit="img", desc="datagen",
               disable=not progress, dynamic_ncols=True)
    if workers > 1 and len(todo) > 1:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(workers) as pool:
            for _, _, n in pool.imap_unordered(_render_shard, todo):
                bar.update(n)
    else:
        for job in todo:
            bar.update(_render_shard(job)[2])
    bar.close()
    index = build_index(out, cfg, vocabulary)
    _atomic_bytes(index_path, lambda fh: fh.write(json.dumps(index, indent=2).encode()))
    return index


def _config_dict(cfg: DatagenConfig) -> dict[str, Any]:
    d = asdict(cfg)
    d["fractions"] = list(cfg.fractions)
    d["n_objects"] = list(cfg.n_objects)
    d["tasks"] = None if cfg.tasks is None else list(cfg.tasks)
    d["objects"] = None if cfg.objects is None else list(cfg.objects)
    d["task_distractors"] = list(cfg.task_distractors)
    return d


def checked_shard_names(root: Path, names: Any) -> list[str]:
    """The shard names of an index, each a relative path inside `root` ("train/shard-00000"); ValueError
    for any other (an absolute path, "..", a link out of the folder): index.json is data, not a map of
    the file system."""
    index = root / "index.json"
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise ValueError(f"{index}: a split's shards must be a list of names, got {names!r:.200}")
    top = root.resolve()
    for name in names:
        parts = PurePosixPath(name).parts
        inside = (root / name).resolve()
        if (not parts or PurePosixPath(name).is_absolute() or "\\" in name or any(p in ("..", ".") for p in parts)
                or not inside.is_relative_to(top)):
            raise ValueError(f"{index}: shard name {name!r} leaves the dataset folder; shards are named like "
                             "'train/shard-00000' (regenerate the data with `langservo datagen`)")
    return list(names)


def build_index(out: Path, cfg: DatagenConfig, vocabulary: Iterable[str]) -> dict[str, Any]:
    """Summarise the shards on disk (counts per split and kind, the phrase vocabulary)."""
    splits: dict[str, Any] = {}
    vocab = set(vocabulary)
    for split, (a, b) in cfg.split_ranges().items():
        shards, n_img, kinds = [], 0, {"object": 0, "part": 0}
        for s, k, _, _ in cfg.shards():
            if s != split:
                continue
            meta = json.loads((out / split / f"{shard_name(k)}.json").read_text())
            shards.append(f"{split}/{shard_name(k)}")
            n_img += len(meta["images"])
            for rec in meta["images"]:
                for r in rec["referents"]:
                    kinds[r["kind"]] = kinds.get(r["kind"], 0) + 1
                    vocab.update(r["phrases"])
        splits[split] = {"scenes": [a, b], "shards": shards, "images": n_img, "referents": kinds}
    return {"format": FORMAT, "config": _config_dict(cfg), "complete": True, "image_size": cfg.image_size,
            "splits": splits, "vocabulary": sorted(vocab)}


# --- reading ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class _Task:
    shard: int
    image: int  # row in the shard
    referent: int  # index into the image's referents; -1 - j for stored negative j


class SimulatedReferringDataset(ReferringDataset):
    """Tasks of one split: every referent of every image; ``include_negatives`` adds the stored negatives
    (empty masks) as tasks too (evaluation of false positives). Shards are loaded into memory on first use.

    Training draws one of the referent's phrasings at random (``rng``); evaluation uses the canonical one.
    """

    name = "sim"

    def __init__(self, root: str | Path, split: str = "train", include_negatives: bool = False) -> None:
        self.root = Path(root)
        index_path = self.root / "index.json"
        if not index_path.is_file():
            raise FileNotFoundError(f"{index_path} not found: generate the data with `langservo datagen --out {root}`")
        self.index = json.loads(index_path.read_text())
        if self.index.get("format") != FORMAT:
            raise ValueError(f"{index_path} is not a {FORMAT} index")
        if not self.index.get("complete"):
            raise ValueError(f"{root}: generation did not finish; run the same `langservo datagen` command again")
        if split not in self.index["splits"]:
            raise ValueError(f"unknown split {split!r}; {root} has {sorted(self.index['splits'])}")
        self.split = split
        self.size = int(self.index["image_size"])
        self.shard_names: list[str] = checked_shard_names(self.root, self.index["splits"][split].get("shards"))
        self.meta: list[list[dict[str, Any]]] = []
        self.tasks: list[_Task] = []
        for s, name in enumerate(self.shard_names):
            images = json.loads((self.root / f"{name}.json").read_text())["images"]
            self.meta.append(images)
            for i, rec in enumerate(images):
                self.tasks.extend(_Task(s, i, j) for j in range(len(rec["referents"])))
                if include_negatives:
                    self.tasks.extend(_Task(s, i, -1 - j) for j in range(len(rec["negatives"])))
        if not self.tasks:
            raise ValueError(f"{root}: split {split!r} has no referents")
        self._arrays: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._vocab = list(self.index.get("vocabulary", []))

    def _shard(self, s: int) -> tuple[np.ndarray, np.ndarray]:
        if s not in self._arrays:
            with np.load(self.root / f"{self.shard_names[s]}.npz", allow_pickle=False) as z:
                self._arrays[s] = (z["rgb"], z["masks"])
        return self._arrays[s]

    def __len__(self) -> int:
        return len(self.tasks)

    def fingerprint(self) -> str:
        """SHA-256 over this split's shards: each .json's bytes, then its arrays in name order (masks, rgb:
        name, dtype, shape, data; not the .npz's bytes, whose zip headers carry the time of writing). The
        arrays are the ones tasks read (``_shard``'s cache), so an evaluation loads each shard once."""
        digest = hashlib.sha256()
        for s, name in enumerate(self.shard_names):
            digest.update((self.root / f"{name}.json").read_bytes())
            rgb, masks = self._shard(s)
            for key, arr in (("masks", masks), ("rgb", rgb)):
                arr = np.ascontiguousarray(arr)
                digest.update(f"{key}:{arr.dtype.str}:{arr.shape}".encode())
                digest.update(arr.data)
        return digest.hexdigest()

    def record(self, index: int) -> dict[str, Any]:
        t = self.tasks[index]
        return self.meta[t.shard][t.image]

    def image_key(self, index: int) -> str:
        t = self.tasks[index]
        return f"{self.shard_names[t.shard]}:{t.image}"

    def positive_phrases(self, index: int) -> frozenset[str]:
        return frozenset(self.record(index)["scene_phrases"])

    def vocabulary(self) -> Sequence[str]:
        return self._vocab

    def sample(self, index: int, rng: np.random.Generator | None = None) -> ReferringSample:
        index = check_index(index, len(self), self.name)
        t = self.tasks[index]
        rec = self.meta[t.shard][t.image]
        rgb, packed = self._shard(t.shard)
        image = rgb[t.image]
        image_id = f"{self.split}/{rec['scene']}"
        if t.referent < 0:
            phrase = rec["negatives"][-1 - t.referent]
            return ReferringSample(image=image, mask=np.zeros((self.size, self.size), bool), phrase=phrase,
                                   task_id=f"{image_id}/neg{-1 - t.referent}", image_id=image_id, kind="negative",
                                   negative=True, meta={"scene": rec["scene"]})
        r = rec["referents"][t.referent]
        phrases = r["phrases"]
        phrase = r["phrase"] if rng is None else phrases[int(rng.integers(len(phrases)))]
        meta = {"name": r["name"], "scene": rec["scene"], "canonical": r["phrase"]}
        if r["parent"] >= 0:
            meta["parent_mask"] = unpack_mask(packed[r["parent"]], self.size)
        return ReferringSample(image=image, mask=unpack_mask(packed[r["mask"]], self.size), phrase=phrase,
                               task_id=f"{image_id}/{t.referent}", image_id=image_id, kind=r["kind"], meta=meta)
