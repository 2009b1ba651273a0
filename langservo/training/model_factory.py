"""Build the CLIPU2Net a training config asks for (and its tokenizer when training from scratch)."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from pathlib import Path

from langservo.training.config import ModelSpec


def build_model(spec: ModelSpec, corpus: Iterable[str] | None = None, work_dir: str | Path | None = None):
    """-> CLIPU2Net ready to train (train mode not set).

    ``build_tokenizer``: a CLIP-format BPE tokenizer is trained on ``corpus`` (the dataset's phrases plus
    whatever the caller adds) and written to ``work_dir/tokenizer``; the text encoder's vocabulary is sized
    to it. Without it the config's tokenizer is used (a real CLIP checkpoint's, typically).
    """
    from langservo.segmentation import CLIPU2Net, CLIPU2NetConfig

    tokenizer = None
    tokenizer_dir = spec.tokenizer
    if spec.build_tokenizer:
        if work_dir is None:
            raise ValueError("build_tokenizer needs a work folder")
        from langservo.segmentation.tokenizer import build_clip_tokenizer

        tokenizer_dir = str(Path(work_dir) / "tokenizer")
        if (Path(tokenizer_dir) / "vocab.json").is_file():  # a resumed run keeps the tokenizer it started with
            from transformers import CLIPTokenizer

            tokenizer = CLIPTokenizer.from_pretrained(tokenizer_dir)
        elif corpus is None:
            raise ValueError(f"no tokenizer in {tokenizer_dir} and no corpus of phrases to build one from")
        else:
            tokenizer = build_clip_tokenizer(list(corpus), tokenizer_dir, vocab_size=spec.tokenizer_vocab_size)

    if spec.pretrained is not None and _authors_model(spec.pretrained):
        # "paper" or a folder of the authors' architecture: fine-tune its decoder, CLIP stays frozen.
        from langservo.segmentation import load_model

        if tokenizer is not None or spec.freeze_backbone is False:
            raise ValueError("the authors' CLIPU2Net trains its decoder on OpenAI's frozen CLIP and tokenizer: "
                             "leave out build_tokenizer and freeze_backbone: false")
        return load_model(spec.pretrained)
    if spec.pretrained is not None:
        spec.check_pretrained()
        model = CLIPU2Net.from_pretrained(spec.pretrained_folder())
        if tokenizer is not None:
            raise ValueError("build_tokenizer cannot be combined with a pretrained model (its text encoder "
                             "was trained with its own tokenizer)")
        cfg = model.config
        if spec.freeze_backbone is not None and spec.freeze_backbone != cfg.freeze_backbone:
            cfg = dataclasses.replace(cfg, freeze_backbone=spec.freeze_backbone)
            model.config = cfg
            model.backbone.cfg = cfg
            model.backbone.clip.requires_grad_(not cfg.freeze_backbone)
        return model

    if spec.compact is not None:
        kwargs = dict(spec.compact)
        if tokenizer is not None:
            kwargs.setdefault("vocab_size", len(tokenizer))
        if tokenizer_dir is not None:
            kwargs["tokenizer"] = tokenizer_dir
        if spec.freeze_backbone is not None:
            kwargs["freeze_backbone"] = spec.freeze_backbone
        cfg = CLIPU2NetConfig.compact(**kwargs)
    else:
        data = dict(spec.config or {})
        if tokenizer_dir is not None:
            data["tokenizer"] = tokenizer_dir
        if spec.freeze_backbone is not None:
            data["freeze_backbone"] = spec.freeze_backbone
        cfg = CLIPU2NetConfig.from_dict(data) if data else CLIPU2NetConfig()
    if cfg.clip_config is not None:
        return CLIPU2Net.random_init(cfg, tokenizer=tokenizer)
    return CLIPU2Net(cfg, tokenizer=tokenizer)


def _authors_model(pretrained: str) -> bool:
    from langservo.segmentation.authors_io import is_authors_folder
    from langservo.segmentation.loading import NAMED_MODELS

    return pretrained in NAMED_MODELS or is_authors_folder(pretrained)
