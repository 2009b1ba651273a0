"""OpenAI's CLIP BPE tokenizer shipped in the package (ids against OpenAI's are in test_authors_parity)."""

from __future__ import annotations

import unicodedata

import pytest
import torch

from langservo.segmentation.bpe import VOCAB_FILE, OpenAITokenizer


@pytest.fixture(scope="module")
def tok() -> OpenAITokenizer:
    return OpenAITokenizer()


def test_vocabulary_and_specials(tok):
    assert VOCAB_FILE.is_file() and (VOCAB_FILE.parent / "LICENSE-bpe_simple_vocab_16e6.txt").is_file()
    assert len(tok) == 49408 and (tok.sot, tok.eot) == (49406, 49407)
    ids = tok(["lemon"])
    assert ids.dtype == torch.int32 and ids.shape == (1, 77)
    assert ids[0, 0] == 49406 and ids[0, 2] == 49407 and int(ids[0, 3:].abs().sum()) == 0


def test_cleaning_rules(tok):
    assert tok.encode("  A   Piece\tof\nFRUIT ") == tok.encode("a piece of fruit")
    assert tok.encode("salt &amp;amp; pepper") == tok.encode("salt & pepper")  # unescaped twice
    composed = "caf\u00e9"
    assert tok.encode(unicodedata.normalize("NFD", composed)) == tok.encode(composed)
    assert tok.encode("don't") == tok.encode("don") + tok.encode("'t")  # CLIP's contraction split


def test_too_long_prompt_is_refused(tok):
    with pytest.raises(ValueError, match="at most 77"):
        tok(["lemon " * 80])
