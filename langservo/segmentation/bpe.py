"""OpenAI's CLIP tokenizer (byte-level BPE, 49408 ids), offline, from the vocabulary shipped in the package.

The rules are OpenAI's ``SimpleTokenizer`` + ``clip.tokenize``: clean the text (ftfy's ``fix_text`` when
ftfy is installed, else Unicode NFC, which is what fix_text amounts to on text without mojibake), unescape
HTML twice, collapse whitespace, lower-case, split with CLIP's regex, BPE each word, then
[<|startoftext|>=49406, ids..., <|endoftext|>=49407] padded with 0 to the context length (int32).
The vocabulary file ``vocab/bpe_simple_vocab_16e6.txt.gz`` is OpenAI's (MIT; see the licence beside it).
"""

from __future__ import annotations

import functools
import gzip
import html
import unicodedata
from collections.abc import Sequence
from pathlib import Path

import regex
import torch

from .tokenizer import bytes_to_unicode

VOCAB_FILE = Path(__file__).resolve().parent / "vocab" / "bpe_simple_vocab_16e6.txt.gz"
N_MERGES = 49152 - 256 - 2  # OpenAI keeps the first 48894 merges of the file
SOT, EOT = "<|startoftext|>", "<|endoftext|>"
PATTERN = regex.compile(r"""<\|startoftext\|>|<\|endoftext\|>|'s|'t|'re|'ve|'m|'ll|'d|[\p{L}]+|[\p{N}]|[^\s\p{L}\p{N}]+""",  # noqa: E501
                        regex.IGNORECASE)


def _fix_text(text: str) -> str:
    try:
        import ftfy
    except ImportError:  # documented fallback: NFC is fix_text's normalisation; mojibake stays unrepaired
        return unicodedata.normalize("NFC", text)
    return ftfy.fix_text(text)


def clean(text: str) -> str:
    """OpenAI's basic_clean + whitespace_clean + lower()."""
    text = html.unescape(html.unescape(_fix_text(text))).strip()
    return " ".join(text.split()).lower()


class OpenAITokenizer:
    """``tok(["a lemon", ...])`` -> (K, context_length) int32 ids, as ``clip.tokenize`` returns them."""

    def __init__(self, vocab_file: str | Path = VOCAB_FILE, context_length: int = 77) -> None:
        path = Path(vocab_file)
        if not path.is_file():
            raise FileNotFoundError(f"CLIP BPE vocabulary {path} is missing "
                                    "(it ships with langservo; reinstall the package)")
        with gzip.open(path, "rt", encoding="utf-8") as fh:
            lines = fh.read().split("\n")[1:N_MERGES + 1]
        merges = [tuple(line.split()) for line in lines]
        self.byte_encoder = bytes_to_unicode()
        vocab = list(self.byte_encoder.values())
        vocab = vocab + [v + "</w>" for v in vocab] + ["".join(m) for m in merges] + [SOT, EOT]
        self.encoder = {t: i for i, t in enumerate(vocab)}
        self.ranks = {m: i for i, m in enumerate(merges)}
        self.sot, self.eot = self.encoder[SOT], self.encoder[EOT]
        self.context_length = int(context_length)
        self._bpe = functools.lru_cache(maxsize=65536)(self._bpe_uncached)

    def __len__(self) -> int:
        return len(self.encoder)

    def _bpe_uncached(self, token: str) -> tuple[str, ...]:
        """Merge the word's symbols by rank, lowest first, until no ranked pair is left."""
        if token in (SOT, EOT):
            return (token,)
        word = list(token[:-1]) + [token[-1] + "</w>"]
        while len(word) > 1:
            pairs = {(a, b) for a, b in zip(word, word[1:])}
            best = min(pairs, key=lambda p: self.ranks.get(p, float("inf")))
            if best not in self.ranks:
                break
            merged, i = [], 0
            while i < len(word):
                if i < len(word) - 1 and (word[i], word[i + 1]) == best:
                    merged.append(word[i] + word[i + 1])
                    i += 2
                else:
                    merged.append(word[i])
                    i += 1
            word = merged
        return tuple(word)

    def encode(self, text: str) -> list[int]:
        """BPE ids of ``text`` without the start/end tokens."""
        ids: list[int] = []
        for token in PATTERN.findall(clean(text)):
            mapped = "".join(self.byte_encoder[b] for b in token.encode("utf-8"))
            ids.extend(self.encoder[t] for t in self._bpe(mapped))
        return ids

    def __call__(self, texts: str | Sequence[str]) -> torch.Tensor:
        if isinstance(texts, str):
            texts = [texts]
        out = torch.zeros(len(texts), self.context_length, dtype=torch.int32)
        for i, text in enumerate(texts):
            ids = [self.sot, *self.encode(text), self.eot]
            if len(ids) > self.context_length:
                raise ValueError(f"prompt {i} ({text[:40]!r}...) is {len(ids)} tokens long; CLIP reads at most "
                                 f"{self.context_length} (start and end tokens included): shorten it")
            out[i, :len(ids)] = torch.tensor(ids, dtype=torch.int32)
        return out
