"""Build a CLIP-format byte-level BPE tokenizer (vocab.json + merges.txt) offline from a text corpus.

The result loads with transformers' CLIPTokenizer: the same normalisation (lower case, whitespace
collapsed), pre-tokenisation regex, byte-to-unicode alphabet and "</w>" end-of-word marker as CLIP's,
with the special tokens <|startoftext|> and <|endoftext|> as the last two ids.
"""

from __future__ import annotations

import json
import os
import unicodedata
from collections import Counter
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import regex

from langservo.atomic import write_text_atomic

BOS = "<|startoftext|>"
EOS = "<|endoftext|>"
END_OF_WORD = "</w>"
# CLIP's pre-tokenisation pattern (special tokens, contractions, letter runs, single digits, punctuation).
PATTERN = regex.compile(r"""<\|startoftext\|>|<\|endoftext\|>|'s|'t|'re|'ve|'m|'ll|'d|[\p{L}]+|[\p{N}]|[^\s\p{L}\p{N}]+""")  # noqa: E501


def bytes_to_unicode() -> dict[int, str]:
    """GPT-2/CLIP reversible byte -> printable unicode character table (256 entries)."""
    bs = list(range(ord("!"), ord("~") + 1)) + list(range(ord("¡"), ord("¬") + 1)) + list(range(ord("®"), ord("ÿ") + 1))
    cs = bs[:]
    n = 0
    for b in range(256):
        if b not in bs:
            bs.append(b)
            cs.append(256 + n)
            n += 1
    return dict(zip(bs, (chr(c) for c in cs)))


def _words(text: str, byte_map: dict[int, str]) -> list[str]:
    text = " ".join(unicodedata.normalize("NFC", text).split()).lower()
    return ["".join(byte_map[b] for b in w.encode("utf-8")) for w in PATTERN.findall(text) if w not in (BOS, EOS)]


def train_bpe(corpus: Iterable[str], n_merges: int) -> list[tuple[str, str]]:
    """Greedy BPE on word counts: repeatedly merge the most frequent adjacent symbol pair."""
    byte_map = bytes_to_unicode()
    counts: Counter[str] = Counter()
    for line in corpus:
        counts.update(_words(line, byte_map))
    words = [(list(w[:-1]) + [w[-1] + END_OF_WORD], c) for w, c in counts.items() if w]
    merges: list[tuple[str, str]] = []
    for _ in range(n_merges):
        pairs: Counter[tuple[str, str]] = Counter()
        for symbols, c in words:
            for a, b in zip(symbols, symbols[1:]):
                pairs[(a, b)] += c
        if not pairs:
            break
        # Ties broken by the pair itself so that the result does not depend on dict order.
        best = max(pairs.items(), key=lambda kv: (kv[1], kv[0]))[0]
        merges.append(best)
        merged = best[0] + best[1]
        for symbols, _c in words:
            i = 0
            while i < len(symbols) - 1:
                if symbols[i] == best[0] and symbols[i + 1] == best[1]:
                    symbols[i:i + 2] = [merged]
                else:
                    i += 1
    return merges


def build_clip_tokenizer(corpus: Iterable[str], out_dir: str | os.PathLike[str], vocab_size: int = 4096) -> Any:
    """Train a CLIP-format tokenizer on ``corpus`` and write it to ``out_dir``; returns the CLIPTokenizer.

    vocab_size: upper bound; 512 byte symbols + merges + 2 specials. It stops early when the corpus has no
    more pairs to merge, so read ``len(tokenizer)`` for the actual size (pass it to the text encoder).
    """
    from transformers import CLIPTokenizer

    base = 2 * 256 + 2
    if vocab_size < base:
        raise ValueError(f"vocab_size must be at least {base} (byte alphabet with and without </w> + 2 specials)")
    merges = train_bpe(corpus, vocab_size - base)
    alphabet = list(bytes_to_unicode().values())
    tokens = alphabet + [c + END_OF_WORD for c in alphabet] + [a + b for a, b in merges]
    vocab: dict[str, int] = {}
    for t in tokens:  # a merge can reproduce an existing symbol only in degenerate corpora; keep first id
        vocab.setdefault(t, len(vocab))
    vocab[BOS] = len(vocab)
    vocab[EOS] = len(vocab)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "vocab.json", json.dumps(vocab, ensure_ascii=False))
    write_text_atomic(out / "merges.txt", "#version: 0.2\n" + "".join(f"{a} {b}\n" for a, b in merges))
    config = {"tokenizer_class": "CLIPTokenizer", "model_max_length": 77, "bos_token": BOS, "eos_token": EOS,
              "unk_token": EOS, "pad_token": EOS, "do_lower_case": True}
    write_text_atomic(out / "tokenizer_config.json", json.dumps(config, indent=2))
    return CLIPTokenizer.from_pretrained(str(out))
