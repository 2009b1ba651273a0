"""Resumable, checksummed downloads: ``<name>.part`` grows (HTTP Range on a retry), is hashed, then renamed."""

from __future__ import annotations

import hashlib
import http.client
import os
import urllib.error
import urllib.request
from pathlib import Path

from .registry import WeightFile

CHUNK = 1 << 20


class ChecksumError(ValueError):
    """A downloaded file's SHA-256 is not the published one (the partial file is removed)."""


def sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(CHUNK):
            h.update(block)
    return h.hexdigest()


def _open(url: str, offset: int, timeout: float):
    headers = {"User-Agent": "langservo", **({"Range": f"bytes={offset}-"} if offset else {})}
    request = urllib.request.Request(url, headers=headers)
    return urllib.request.urlopen(request, timeout=timeout)  # noqa: S310 - https/http URLs of the registry


def _append(response, part: Path, offset: int, progress: bool, label: str) -> None:
    """Stream the response body onto ``part`` (from ``offset``, or from 0 when the server ignored Range)."""
    from tqdm import tqdm

    resumed = offset > 0 and response.status == 206
    if not resumed:
        offset = 0
    length = response.headers.get("Content-Length")
    total = offset + int(length) if length is not None else None
    with open(part, "ab" if resumed else "wb") as fh, tqdm(total=total, initial=offset, unit="B", unit_scale=True,
                                                           desc=label, disable=not progress) as bar:
        try:
            while block := response.read(CHUNK):
                fh.write(block)
                bar.update(len(block))
        except (http.client.HTTPException, OSError) as exc:
            raise ConnectionError(f"download of {label} interrupted after {fh.tell()} bytes ({type(exc).__name__}); "
                                  "run the fetch again to resume it") from exc
        finally:
            fh.flush()
            os.fsync(fh.fileno())
    if total is not None and part.stat().st_size != total:
        raise ConnectionError(f"download of {label} ended at {part.stat().st_size} of {total} bytes; run the fetch "
                              "again to resume it")


def fetch(file: WeightFile, folder: Path, progress: bool = True, timeout: float = 60.0) -> Path:
    """Download ``file`` into ``folder`` unless it is there; resumes a ``.part`` left by an interrupted run.

    Raises ChecksumError (and drops the .part) on a SHA-256 mismatch, OSError/URLError when unreachable
    (the .part is kept for the next try)."""
    folder.mkdir(parents=True, exist_ok=True)
    target, part = folder / file.name, folder / f"{file.name}.part"
    if target.is_file():
        return target
    offset = part.stat().st_size if part.is_file() else 0
    try:
        response = _open(file.url, offset, timeout)
    except urllib.error.HTTPError as exc:
        if exc.code != 416 or not offset:  # 416: the .part is already complete
            raise
    else:
        with response:
            _append(response, part, offset, progress, file.name)
    if file.sha256 is not None:
        digest = sha256_of(part)
        if digest != file.sha256:
            part.unlink(missing_ok=True)
            raise ChecksumError(f"{file.name} from {file.url}: SHA-256 {digest}, expected {file.sha256}; "
                                "the download was removed, run the fetch again")
    os.replace(part, target)
    return target
