"""CLIP weights from OpenAI state_dicts, TorchScript archives and transformers folders, in OpenAI's layout."""

from __future__ import annotations

import pickle
import zipfile

import pytest
import torch

from langservo.segmentation.clip_weights import load_clip_state, read_torchscript_tensors
from langservo.segmentation.openai_clip import CLIPArch, OpenAICLIP, build_openai_clip, interpolate_pos_embed

ARCH = CLIPArch(embed_dim=64, image_resolution=64, vision_layers=3, vision_width=64, vision_patch_size=16,
                context_length=77, vocab_size=300, text_width=64, text_layers=2)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _ids(vocab: int) -> torch.Tensor:
    """Two prompts in OpenAI's form: start id, words, end id (the largest id), zero padding."""
    ids = torch.zeros(2, 77, dtype=torch.long)
    ids[0, :4] = torch.tensor([vocab - 2, 5, 17, vocab - 1])
    ids[1, :3] = torch.tensor([vocab - 2, 42, vocab - 1])
    return ids


def test_architecture_from_shapes_and_state_roundtrip(tmp_path):
    from safetensors.torch import save_file

    torch.manual_seed(0)
    model = OpenAICLIP(ARCH).half()
    state = model.state_dict()
    assert CLIPArch.from_state_dict(state) == ARCH
    torch.save(state, tmp_path / "clip.pt")
    save_file({k: v.contiguous() for k, v in state.items()}, str(tmp_path / "clip.safetensors"))
    for name in ("clip.pt", "clip.safetensors"):
        loaded = build_openai_clip(load_clip_state(tmp_path / name))
        assert all(torch.equal(v.float(), state[k].float()) for k, v in loaded.state_dict().items())
        assert loaded.text_projection.dtype == torch.float32


@pytest.mark.filterwarnings("ignore::torch.jit.TracerWarning", "ignore::DeprecationWarning")
def test_torchscript_archive_read_without_running_code(tmp_path):
    torch.manual_seed(1)
    model = OpenAICLIP(ARCH).eval()
    traced = torch.jit.trace_module(model, {"encode_text": (_ids(ARCH.vocab_size),)})
    traced.save(str(tmp_path / "ViT.pt"))
    state = load_clip_state(tmp_path / "ViT.pt")
    assert set(state) == set(model.state_dict())  # the causal-mask attribute is left out
    assert all(torch.equal(state[k], v) for k, v in model.state_dict().items())


def test_torchscript_reader_refuses_other_objects(tmp_path):
    class Evil:
        def __reduce__(self):
            import os

            return (os.system, ("echo should-not-run",))

    path = tmp_path / "evil.pt"
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("evil/data.pkl", pickle.dumps({"x": Evil()}, protocol=2))
        zf.writestr("evil/code/__torch__/m.py", "")
    with pytest.raises(pickle.UnpicklingError, match="refusing to load"):
        read_torchscript_tensors(path)


def test_transformers_folder_matches_transformers(tmp_path):
    from transformers import CLIPConfig, CLIPModel

    torch.manual_seed(2)
    vocab = 300
    cfg = CLIPConfig(
        projection_dim=64,
        text_config=dict(vocab_size=vocab, hidden_size=64, intermediate_size=256, num_attention_heads=1,
                         num_hidden_layers=2, max_position_embeddings=77, hidden_act="quick_gelu",
                         eos_token_id=vocab - 1, bos_token_id=vocab - 2, pad_token_id=0),
        vision_config=dict(hidden_size=64, intermediate_size=256, num_attention_heads=1, num_hidden_layers=3,
                           image_size=64, patch_size=16, hidden_act="quick_gelu"),
    )
    hf = CLIPModel(cfg).eval()
    hf.save_pretrained(tmp_path / "hf")
    ours = build_openai_clip(load_clip_state(tmp_path / "hf"))
    assert ours.arch == ARCH
    pixels, ids = torch.randn(2, 3, 64, 64), _ids(vocab)
    with torch.no_grad():
        ref = hf.vision_model(pixel_values=pixels, output_hidden_states=True).hidden_states
        last, kept = ours.encode_image(pixels, keep=(0, 1))
        for i, x in enumerate([*kept, last]):
            assert (x.permute(1, 0, 2) - ref[i + 1]).abs().max() < 1e-5, f"vision block {i}"
        text = hf.get_text_features(input_ids=ids)
        text = getattr(text, "pooler_output", text)
        assert (ours.encode_text(ids) - text).abs().max() < 1e-5


def test_positional_interpolation_uses_dino_offset():
    pos = torch.randn(14 * 14 + 1, 8)
    out = interpolate_pos_embed(pos, 16, 336)
    assert out.shape == (1, 442, 8) and torch.equal(out[0, 0], pos[0])
    grid = pos[1:].reshape(1, 14, 14, 8).permute(0, 3, 1, 2)
    by_size = torch.nn.functional.interpolate(grid, size=(21, 21), mode="bicubic", align_corners=False)
    assert not torch.allclose(out[0, 1:], by_size.permute(0, 2, 3, 1).reshape(-1, 8))  # +0.1 moves the grid
    assert interpolate_pos_embed(pos, 16, 224) is pos


def test_missing_source_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="ViT-B-16.pt"):
        load_clip_state(tmp_path / "nothing.pt")
    torch.save({"weight": torch.zeros(2)}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="no ViT CLIP weights"):
        load_clip_state(tmp_path / "other.pt")
