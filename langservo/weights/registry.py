"""The files of the named models, their sources and the cache folder they live in."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class WeightFile:
    """One downloadable file: its name in the cache, its URL, its SHA-256 (None: not published)."""

    name: str
    url: str
    sha256: str | None
    what: str


OPENAI_VIT_B16 = WeightFile(
    name="ViT-B-16.pt",
    url="https://openaipublic.azureedge.net/clip/models/"
        "5806e77cd80f8b59890b7e101eabd078d9fb84e6937f9e85e4ecb61988df416f/ViT-B-16.pt",
    sha256="5806e77cd80f8b59890b7e101eabd078d9fb84e6937f9e85e4ecb61988df416f",  # OpenAI puts it in the URL
    what="OpenAI CLIP ViT-B/16 (TorchScript archive, about 350 MB)",
)
AUTHORS_DECODER = WeightFile(
    name="clipu2net-rd64-fine-ViT-B-16.pt",
    url="https://github.com/cjiang2/CLIPU2Net/raw/main/checkpoints/clipu2net-rd64-fine-ViT-B-16.pt",
    sha256=None,
    what="the authors' CLIPU2Net decoder checkpoint (fine, rd64)",
)

# Named models: --model NAME and `langservo weights fetch NAME`. Files: (CLIP, decoder checkpoint).
MODELS: dict[str, tuple[WeightFile, WeightFile]] = {"paper": (OPENAI_VIT_B16, AUTHORS_DECODER)}


def weights_dir() -> Path:
    """$LANGSERVO_WEIGHTS, else $LANGSERVO_HOME/weights, else $XDG_CACHE_HOME (~/.cache)/langservo/weights."""
    if os.environ.get("LANGSERVO_WEIGHTS"):
        return Path(os.environ["LANGSERVO_WEIGHTS"]).expanduser()
    if os.environ.get("LANGSERVO_HOME"):
        return Path(os.environ["LANGSERVO_HOME"]).expanduser() / "weights"
    cache = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(cache).expanduser() / "langservo" / "weights"


def model_files(name: str) -> tuple[WeightFile, ...]:
    if name not in MODELS:
        raise ValueError(f"unknown model {name!r}; named models: {', '.join(sorted(MODELS))}")
    return MODELS[name]


class WeightsMissingError(FileNotFoundError):
    """Files of a named model are not in the cache (e.g. offline)."""


def missing_message(name: str, missing: list[WeightFile], folder: Path, reason: str = "") -> str:
    lines = [f"the {name!r} model needs {len(missing)} file(s) that are not in {folder}"
             + (f" ({reason})" if reason else "") + ":"]
    lines += [f"  {f.name}: {f.what}\n    from {f.url}" for f in missing]
    lines.append(f"Run `langservo weights fetch {name}` where the internet is reachable, or download them by hand "
                 f"into {folder} (or point LANGSERVO_WEIGHTS at the folder that holds them).")
    return "\n".join(lines)


def require(name: str) -> tuple[Path, ...]:
    """Paths of a named model's files; WeightsMissingError naming each missing file, URL and folder."""
    folder = weights_dir()
    files = model_files(name)
    missing = [f for f in files if not (folder / f.name).is_file()]
    if missing:
        raise WeightsMissingError(missing_message(name, missing, folder))
    return tuple(folder / f.name for f in files)


def available(name: str) -> bool:
    """Whether every file of a named model is in the weights cache (nothing is downloaded)."""
    folder = weights_dir()
    return all((folder / f.name).is_file() for f in model_files(name))
