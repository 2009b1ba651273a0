"""CLIP weights from where users have them, as a state_dict with OpenAI's names.

Sources: an OpenAI-format state_dict (``.pt`` via ``torch.load(weights_only=True)``, or ``.safetensors``),
OpenAI's TorchScript ``ViT-B-16.pt`` archive (its tensors are read from the zip by a restricted
unpickler that rebuilds tensors and plain attribute records only: none of the archive's code runs),
and a Hugging Face CLIP folder or hub id (transformers' names converted to OpenAI's). Nothing else is
unpickled.
"""

from __future__ import annotations

import os
import pickle
import re
import zipfile
from collections import OrderedDict
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

_STORAGE_DTYPES = {
    "HalfStorage": torch.float16, "FloatStorage": torch.float32, "DoubleStorage": torch.float64,
    "BFloat16Storage": torch.bfloat16, "LongStorage": torch.int64, "IntStorage": torch.int32,
    "ShortStorage": torch.int16, "CharStorage": torch.int8, "ByteStorage": torch.uint8, "BoolStorage": torch.bool,
}


_JIT_CONTAINERS = {**{f"build_{t}list": list for t in ("int", "float", "double", "bool", "tensor")},
                   "restore_type_tag": lambda value, _type=None: value}


class _Record:
    """Stands in for a TorchScript class (``__torch__.*``): keeps the attributes it is built with."""

    def __setstate__(self, state: Any) -> None:
        self.__dict__["_state"] = state


def _rebuild_tensor(storage: torch.Tensor, offset: int, size: tuple, stride: tuple, *_: Any) -> torch.Tensor:
    return torch.as_strided(storage, tuple(size), tuple(stride), offset).clone()


def _rebuild_parameter(tensor: torch.Tensor, *_: Any) -> torch.Tensor:
    return tensor


class _TensorOnlyUnpickler(pickle.Unpickler):
    """Rebuilds tensors (storages from the zip's ``data/`` entries) and records; refuses any other global."""

    def __init__(self, fh: Any, archive: zipfile.ZipFile, prefix: str) -> None:
        super().__init__(fh)
        self.archive, self.prefix = archive, prefix
        self._records: dict[str, type] = {}

    def find_class(self, module: str, name: str) -> Any:
        if module == "torch._utils" and name == "_rebuild_tensor_v2":
            return _rebuild_tensor
        if module == "torch._utils" and name == "_rebuild_parameter":
            return _rebuild_parameter
        if module == "torch" and name in _STORAGE_DTYPES:
            return _STORAGE_DTYPES[name]
        if module == "collections" and name == "OrderedDict":
            return OrderedDict
        if module == "torch.jit._pickle" and name in _JIT_CONTAINERS:  # typed lists / tags: the plain value
            return _JIT_CONTAINERS[name]
        if module.startswith("__torch__"):
            return self._records.setdefault(f"{module}.{name}", type(name, (_Record,), {}))
        raise pickle.UnpicklingError(f"refusing to load {module}.{name} from a TorchScript archive "
                                     "(only tensors are read)")

    def persistent_load(self, pid: Any) -> torch.Tensor:
        if not (isinstance(pid, tuple) and len(pid) >= 3 and pid[0] == "storage"):
            raise pickle.UnpicklingError(f"unexpected persistent id {pid!r}")
        dtype, key = pid[1], str(pid[2])
        if not isinstance(dtype, torch.dtype):
            raise pickle.UnpicklingError(f"unexpected storage type {dtype!r}")
        data = bytearray(self.archive.read(f"{self.prefix}data/{key}"))
        return torch.frombuffer(data, dtype=dtype) if data else torch.empty(0, dtype=dtype)


def _flatten(obj: Any, prefix: str, out: dict[str, torch.Tensor]) -> None:
    state = obj.__dict__.get("_state", obj.__dict__) if isinstance(obj, _Record) else obj
    if not isinstance(state, Mapping):
        return
    for name, value in state.items():
        if isinstance(value, torch.Tensor):
            out[prefix + str(name)] = value
        elif isinstance(value, (_Record, Mapping)):
            _flatten(value, f"{prefix}{name}.", out)


def is_torchscript(path: Path) -> bool:
    """A TorchScript archive: a zip with a ``code/`` folder (torch.save archives have none)."""
    if not zipfile.is_zipfile(path):
        return False
    with zipfile.ZipFile(path) as zf:
        return any("/code/" in n for n in zf.namelist())


def read_torchscript_tensors(path: str | os.PathLike[str]) -> dict[str, torch.Tensor]:
    """Every tensor attribute of a TorchScript archive's module tree, by dotted name (CPU; no code run)."""
    with zipfile.ZipFile(path) as zf:
        pkl = next((n for n in zf.namelist() if n.endswith("/data.pkl") and n.count("/") == 1), None)
        if pkl is None:
            raise ValueError(f"{path}: a zip without <name>/data.pkl is not a TorchScript archive")
        prefix = pkl[: -len("data.pkl")]
        with zf.open(pkl) as fh:
            root = _TensorOnlyUnpickler(fh, zf, prefix).load()
    out: dict[str, torch.Tensor] = {}
    _flatten(root, "", out)
    return out


_HF_LAYER = {"self_attn.out_proj": "attn.out_proj", "layer_norm1": "ln_1", "layer_norm2": "ln_2",
             "mlp.fc1": "mlp.c_fc", "mlp.fc2": "mlp.c_proj"}
_HF_FIXED = {
    "text_model.embeddings.token_embedding.weight": "token_embedding.weight",
    "text_model.embeddings.position_embedding.weight": "positional_embedding",
    "text_model.final_layer_norm.weight": "ln_final.weight", "text_model.final_layer_norm.bias": "ln_final.bias",
    "vision_model.embeddings.class_embedding": "visual.class_embedding",
    "vision_model.embeddings.patch_embedding.weight": "visual.conv1.weight",
    "vision_model.embeddings.position_embedding.weight": "visual.positional_embedding",
    "vision_model.pre_layrnorm.weight": "visual.ln_pre.weight", "vision_model.pre_layrnorm.bias": "visual.ln_pre.bias",
    "vision_model.post_layernorm.weight": "visual.ln_post.weight",
    "vision_model.post_layernorm.bias": "visual.ln_post.bias",
    "logit_scale": "logit_scale",
}
_HF_BLOCK = re.compile(r"^(text|vision)_model\.encoder\.layers\.(\d+)\.(.+)\.(weight|bias)$")


def hf_to_openai(sd: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """transformers CLIPModel names -> OpenAI's (q/k/v packed into in_proj, projections transposed)."""
    out: dict[str, torch.Tensor] = {}
    qkv: dict[str, dict[str, torch.Tensor]] = {}
    for key, value in sd.items():
        if key.endswith("position_ids"):
            continue
        if key in _HF_FIXED:
            out[_HF_FIXED[key]] = value
        elif key == "text_projection.weight":
            out["text_projection"] = value.t().contiguous()
        elif key == "visual_projection.weight":
            out["visual.proj"] = value.t().contiguous()
        elif m := _HF_BLOCK.match(key):
            tower, layer, part, kind = m.groups()
            base = f"{'visual.' if tower == 'vision' else ''}transformer.resblocks.{layer}."
            if part in ("self_attn.q_proj", "self_attn.k_proj", "self_attn.v_proj"):
                qkv.setdefault(f"{base}attn.in_proj_{kind}", {})[part[-6]] = value
            elif part in _HF_LAYER:
                out[f"{base}{_HF_LAYER[part]}.{kind}"] = value
            else:
                raise ValueError(f"unknown transformers CLIP tensor {key}")
        else:
            raise ValueError(f"unknown transformers CLIP tensor {key}")
    for name, parts in qkv.items():
        out[name] = torch.cat([parts["q"], parts["k"], parts["v"]], dim=0)
    return out


def to_openai_names(sd: Mapping[str, torch.Tensor], where: str) -> dict[str, torch.Tensor]:
    """OpenAI names from OpenAI's (possibly ``clip.``-prefixed, as in a full CLIPU2Net state) or transformers'."""
    if "vision_model.embeddings.patch_embedding.weight" in sd:
        return hf_to_openai(sd)
    if "clip.visual.conv1.weight" in sd:
        sd = {k[5:]: v for k, v in sd.items() if k.startswith("clip.")}
    if "visual.conv1.weight" not in sd:
        raise ValueError(f"{where} holds no ViT CLIP weights in OpenAI's or transformers' layout "
                         f"(first names: {', '.join(list(sd)[:4])})")
    return {k: v for k, v in sd.items() if not k.endswith(".attn_mask")}  # JIT archives keep the causal mask


def clip_tensors_only(sd: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The tensors an OpenAICLIP of this architecture holds: a TorchScript archive also keeps attributes
    that are no weights (attention masks, input_resolution / context_length / vocab_size)."""
    from .openai_clip import CLIPArch, OpenAICLIP

    with torch.device("meta"):
        names = set(OpenAICLIP(CLIPArch.from_state_dict(sd)).state_dict())
    return {k: v for k, v in sd.items() if k in names}


def read_state_file(path: str | os.PathLike[str]) -> dict[str, torch.Tensor]:
    """A plain state_dict from .safetensors or a torch.save file (``weights_only``); nested under
    "state_dict"/"model" is accepted. Raises ValueError for anything else."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"weights file {str(path)!r} does not exist")
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        return dict(load_file(str(path)))
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # weights_only refuses anything but tensors and plain containers
        raise ValueError(f"{path} is not a plain state_dict that torch.load(weights_only=True) reads: {exc}") from exc
    for key in ("state_dict", "model"):
        if isinstance(data, Mapping) and isinstance(data.get(key), Mapping):
            data = data[key]
    if not isinstance(data, Mapping) or not all(isinstance(v, torch.Tensor) for v in data.values()):
        raise ValueError(f"{path} does not hold a state_dict (a mapping of names to tensors)")
    return dict(data)


def load_clip_state(source: str | os.PathLike[str]) -> dict[str, torch.Tensor]:
    """OpenAI-named CLIP tensors from a file (state_dict / TorchScript), a transformers folder or a hub id."""
    path = Path(os.path.expanduser(str(source)))
    if path.is_dir():
        return hf_to_openai(_hf_state(str(path)))
    if path.is_file():
        if is_torchscript(path):
            return clip_tensors_only(to_openai_names(read_torchscript_tensors(path), str(path)))
        return to_openai_names(read_state_file(path), str(path))
    if re.fullmatch(r"[\w.-]+/[\w.-]+", str(source)) and not str(source).startswith((".", "/")):
        return hf_to_openai(_hf_state(str(source)))
    raise FileNotFoundError(f"CLIP weights {str(source)!r}: no such file or folder (give OpenAI's ViT-B-16.pt, an "
                            "OpenAI-format .pt/.safetensors state_dict, a transformers CLIP folder or a hub id)")


def _hf_state(source: str) -> dict[str, torch.Tensor]:
    """A transformers CLIPModel's state_dict (local folder / cache first; see backbone.load_clip_model)."""
    from .backbone import load_clip_model
    from .config import CLIPU2NetConfig

    return load_clip_model(CLIPU2NetConfig(backbone=source)).state_dict()
