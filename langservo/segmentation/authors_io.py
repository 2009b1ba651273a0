"""Loading and writing the authors' CLIPU2Net: their checkpoint file, and our model folder for it.

Their checkpoint is a torch.save'd plain state_dict (read with ``weights_only=True``; .safetensors works
too) holding the decoder tensors and optionally the ``clip.`` ones. Our folder for the same model is
``model.safetensors`` (the same names) + ``config.json`` (section "authors") + ``MODEL_CARD.md``; it
stores CLIP too unless asked not to, and then names where CLIP comes from.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch

from langservo.atomic import write_atomic_with, write_text_atomic

from .authors import AuthorsCLIPU2Net, AuthorsConfig, split_clip
from .checkpoint import check_state_dict
from .clip_weights import load_clip_state, read_state_file, to_openai_names
from .openai_clip import CLIPArch, load_openai_state

FOLDER_FORMAT = "langservo.clipu2net-authors/1"
WEIGHTS_NAME = "model.safetensors"


class CLIPWeightsMissingError(FileNotFoundError):
    """An authors' decoder checkpoint without CLIP weights, and no CLIP source given."""


def build_authors_model(decoder: dict[str, torch.Tensor], clip_state: dict[str, torch.Tensor],
                        cfg: AuthorsConfig | None = None, where: str = "checkpoint") -> AuthorsCLIPU2Net:
    """An AuthorsCLIPU2Net (eval, float32) from decoder tensors and OpenAI-named CLIP tensors.

    The architecture comes from the shapes unless ``cfg`` is given. Raises ValueError listing any decoder
    tensor that is missing, unexpected or of another shape.
    """
    arch = CLIPArch.from_state_dict(clip_state)
    cfg = cfg or AuthorsConfig.from_checkpoint(decoder, arch)
    model = AuthorsCLIPU2Net(cfg)
    load_openai_state(model.clip, clip_state)
    model.clip.visual.set_resolution(cfg.image_size)
    model.clip.requires_grad_(False)
    problems = check_state_dict(model.decoder_state_dict(), decoder)
    if problems:
        raise ValueError(f"{where} does not fit the authors' CLIPU2Net ({len(problems)} problem(s)):\n  "
                         + "\n  ".join(problems))
    model.load_state_dict({k: v.float() for k, v in decoder.items()}, strict=False)
    return model.eval()


def load_authors_checkpoint(checkpoint: str | os.PathLike[str], clip: str | os.PathLike[str] | None = None,
                            device: str | torch.device = "cpu", image_size: int | None = None) -> AuthorsCLIPU2Net:
    """The authors' model from their checkpoint file; CLIP from ``clip`` (any source load_clip_state reads)
    or, when None, from the checkpoint's own ``clip.`` tensors. ``image_size``: the input side (None: their
    336, which their checkpoint does not record)."""
    decoder, clip_in_file = split_clip(read_state_file(checkpoint))
    if clip is not None:
        clip_state = load_clip_state(clip)
    elif clip_in_file:
        clip_state = to_openai_names(clip_in_file, str(checkpoint))
    else:
        raise CLIPWeightsMissingError(
            f"{checkpoint} holds the decoder only (no clip.* tensors): give the CLIP weights too, e.g. "
            "--clip ViT-B-16.pt (OpenAI's file; `langservo weights fetch paper` downloads it)")
    cfg = None
    if image_size is not None:
        cfg = AuthorsConfig.from_checkpoint(decoder, CLIPArch.from_state_dict(clip_state), image_size=image_size)
    model = build_authors_model(decoder, clip_state, cfg, where=str(checkpoint))
    model.backbone_source = "checkpoint" if clip is None else "openai"
    model.clip_source = None if clip is None else _source_name(clip)
    return model.to(device)


def _source_name(clip: str | os.PathLike[str]) -> str:
    """A CLIP source as a folder can name it later: an absolute path for a file/folder, else the hub id."""
    path = Path(os.path.expanduser(str(clip)))
    return str(path.resolve()) if path.exists() else str(clip)


def _compact(name: str, t: torch.Tensor) -> torch.Tensor:
    """CLIP tensors in float16 where that is exact (OpenAI's weights are float16), everything else float32."""
    t = t.detach().float().contiguous().cpu()
    if name.startswith("clip.") and torch.equal(t.half().float(), t):
        return t.half()
    return t


def _state(model: AuthorsCLIPU2Net, include_clip: bool) -> dict[str, torch.Tensor]:
    state = model.state_dict() if include_clip else model.decoder_state_dict()
    return {k: _compact(k, v) for k, v in state.items()}


def write_authors_checkpoint(model: AuthorsCLIPU2Net, path: str | os.PathLike[str], include_clip: bool = False) -> Path:
    """Write the model in the authors' format: a torch.save'd plain state_dict (``.safetensors`` by suffix),
    the decoder only (what their demo loads with strict=False) or with the ``clip.`` tensors."""
    path = Path(path)
    state = _state(model, include_clip)
    if path.suffix == ".safetensors":
        from safetensors.torch import save_file

        return write_atomic_with(path, lambda tmp: save_file(state, tmp))
    return write_atomic_with(path, lambda tmp: torch.save(state, tmp))


MODEL_CARD = """# CLIPU2Net (the authors' released architecture)

Converted by langservo from {source}. Architecture: the authors' CLIPU2Net (cjiang2/CLIPU2Net):
OpenAI CLIP ViT (width {vw}, {vl} blocks, patch {patch}) frozen, input {size} px, decoder d_model {d},
{layers} masked fusion layers, mini U2-Net with {ch} channels. Trainable (decoder) parameters:
{params:,} ({mb:.2f} MB in float32).

CLIP weights stored here: {clip_stored}.{clip_note}

Tensor names are the authors' (proj.*, blocks.*, multimodal.*, saliency.*, clip.*), so
`langservo weights convert --to authors` gives back a file their code loads.
Load: `langservo segment IMAGE --prompt P --model {folder_name}` or `langservo.segmentation.load_model(DIR)`.
"""


def save_authors_folder(model: AuthorsCLIPU2Net, directory: str | os.PathLike[str], include_clip: bool = True,
                        source: str = "a CLIPU2Net in the authors' format", clip_source: str | None = None) -> Path:
    """Write our model folder for the authors' model: model.safetensors + config.json + MODEL_CARD.md."""
    from safetensors.torch import save_file

    directory = Path(directory)
    state = _state(model, include_clip)
    write_atomic_with(directory / WEIGHTS_NAME, lambda tmp: save_file(state, tmp, metadata={"format": FOLDER_FORMAT}))
    cfg, summary = model.config, model.parameter_summary()
    extra = {"format": FOLDER_FORMAT, "authors": cfg.to_dict(), "clip_stored": include_clip,
             "clip_source": None if include_clip else clip_source, "summary": summary}
    write_text_atomic(directory / "config.json", json.dumps(extra, indent=2, sort_keys=True) + "\n")
    note = "" if include_clip else f" Give CLIP when loading (--clip FILE), e.g. {clip_source or 'ViT-B-16.pt'}."
    write_text_atomic(directory / "MODEL_CARD.md", MODEL_CARD.format(
        source=source, vw=cfg.clip.vision_width, vl=cfg.clip.vision_layers, patch=cfg.clip.vision_patch_size,
        size=cfg.image_size, d=cfg.d_model, layers=cfg.fusion_layers, ch=cfg.n_channels,
        params=summary["trainable_params"], mb=summary["trainable_mb"], clip_stored="yes" if include_clip else "no",
        clip_note=note, folder_name=directory.name))
    return directory


def is_authors_folder(directory: str | os.PathLike[str]) -> bool:
    path = Path(directory) / "config.json"
    if not path.is_file():
        return False
    try:
        return "authors" in json.loads(path.read_text())
    except (ValueError, OSError):
        return False


def load_authors_folder(directory: str | os.PathLike[str], clip: str | os.PathLike[str] | None = None,
                        device: str | torch.device = "cpu") -> AuthorsCLIPU2Net:
    """Load a folder written by save_authors_folder; ``clip`` (or the folder's clip_source) when CLIP is not stored."""
    from safetensors.torch import load_file

    directory = Path(directory)
    meta = json.loads((directory / "config.json").read_text())
    cfg = AuthorsConfig.from_dict(meta["authors"])
    decoder, clip_in_file = split_clip(load_file(str(directory / WEIGHTS_NAME)))
    source = clip or (None if clip_in_file else meta.get("clip_source"))
    if source is None and not clip_in_file:
        raise CLIPWeightsMissingError(f"{directory} stores no CLIP weights and names no source: pass --clip FILE")
    clip_state = load_clip_state(source) if source is not None else to_openai_names(clip_in_file, str(directory))
    model = build_authors_model(decoder, clip_state, cfg, where=str(directory / WEIGHTS_NAME))
    model.backbone_source = "checkpoint" if source is None else "openai"
    model.clip_source = None if source is None else _source_name(source)
    return model.to(device)


def load_named_model(name: str, device: str | torch.device = "cpu") -> AuthorsCLIPU2Net:
    """A released model from the weights cache ("paper": OpenAI's ViT-B-16.pt + the authors' decoder).
    Raises WeightsMissingError listing the missing files, their URLs and the folder to put them in."""
    from langservo.weights.registry import require

    clip, decoder = require(name)
    return load_authors_checkpoint(decoder, clip, device=device)


def convert(src: str | os.PathLike[str], out: str | os.PathLike[str], to: str = "ours",
            clip: str | os.PathLike[str] | None = None, include_clip: bool = True,
            image_size: int | None = None) -> Path:
    """Authors' checkpoint file <-> our model folder. ``to``: "ours" (a folder) or "authors" (a file)."""
    if to not in ("ours", "authors"):
        raise ValueError(f"convert: to must be 'ours' or 'authors', not {to!r}")
    src = Path(src)
    if src.is_dir():
        if not is_authors_folder(src):
            raise ValueError(f"{src} is not a model folder of the authors' architecture (config.json has no 'authors')")
        model = load_authors_folder(src, clip=clip)
    else:
        model = load_authors_checkpoint(src, clip=clip, image_size=image_size)
    if to == "authors":
        return write_authors_checkpoint(model, out, include_clip=include_clip)
    if not include_clip and model.clip_source is None:
        raise ValueError(f"{src} brings its own CLIP weights and no --clip source was given: a folder without CLIP "
                         "could not be loaded again; drop --no-clip or give --clip FILE")
    clip_source = None if include_clip else model.clip_source
    return save_authors_folder(model, out, include_clip=include_clip, source=str(src), clip_source=clip_source)
