"""langservo.weights: cache folder, resumable checksummed downloads from a real local HTTP server, and the
offline message of --model paper."""

from __future__ import annotations

import hashlib
import http.server
import os
import threading

import pytest

from langservo.weights import registry
from langservo.weights.download import ChecksumError, fetch
from langservo.weights.registry import WeightFile

PAYLOAD = os.urandom(3 * (1 << 20) + 12345)


class _Server(http.server.ThreadingHTTPServer):
    cut_after: int | None = None  # the next GET stops sending after this many bytes, once
    ranges: list[str | None]


class _Handler(http.server.BaseHTTPRequestHandler):
    def log_message(self, *args) -> None:  # quiet
        pass

    def do_GET(self) -> None:  # noqa: N802
        server: _Server = self.server  # type: ignore[assignment]
        header = self.headers.get("Range")
        server.ranges.append(header)
        start = int(header.split("=")[1].split("-")[0]) if header else 0
        if start >= len(PAYLOAD):
            self.send_response(416)
            self.end_headers()
            return
        body = PAYLOAD[start:]
        self.send_response(206 if header else 200)
        if header:
            self.send_header("Content-Range", f"bytes {start}-{len(PAYLOAD) - 1}/{len(PAYLOAD)}")
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        cut, server.cut_after = server.cut_after, None
        self.wfile.write(body if cut is None else body[:cut])
        if cut is not None:
            self.wfile.flush()
            self.close_connection = True


@pytest.fixture()
def server():
    srv = _Server(("127.0.0.1", 0), _Handler)
    srv.ranges = []
    thread = threading.Thread(target=srv.serve_forever, daemon=True)
    thread.start()
    yield srv
    srv.shutdown()
    srv.server_close()


def _file(server: _Server, sha: str | None) -> WeightFile:
    return WeightFile(name="blob.bin", url=f"http://127.0.0.1:{server.server_address[1]}/blob.bin", sha256=sha,
                      what="test")


def test_interrupted_download_resumes_with_range(server, tmp_path):
    sha = hashlib.sha256(PAYLOAD).hexdigest()
    server.cut_after = 1_000_000
    with pytest.raises(ConnectionError, match="resume"):
        fetch(_file(server, sha), tmp_path, progress=False, timeout=10)
    part = tmp_path / "blob.bin.part"
    assert not (tmp_path / "blob.bin").exists()
    assert 0 < part.stat().st_size < len(PAYLOAD)
    done = part.stat().st_size
    path = fetch(_file(server, sha), tmp_path, progress=False, timeout=10)
    assert path.read_bytes() == PAYLOAD and not part.exists()
    assert server.ranges == [None, f"bytes={done}-"]
    assert fetch(_file(server, sha), tmp_path, progress=False) == path  # present: no request
    assert len(server.ranges) == 2


def test_checksum_mismatch_removes_the_download(server, tmp_path):
    with pytest.raises(ChecksumError, match="SHA-256"):
        fetch(_file(server, "0" * 64), tmp_path, progress=False, timeout=10)
    assert list(tmp_path.iterdir()) == []


def test_unknown_checksum_is_accepted(server, tmp_path):
    assert fetch(_file(server, None), tmp_path, progress=False, timeout=10).read_bytes() == PAYLOAD


def test_cache_folder_env(monkeypatch, tmp_path):
    monkeypatch.delenv("LANGSERVO_WEIGHTS", raising=False)
    monkeypatch.setenv("LANGSERVO_HOME", str(tmp_path / "home"))
    assert registry.weights_dir() == tmp_path / "home" / "weights"
    monkeypatch.setenv("LANGSERVO_WEIGHTS", str(tmp_path / "w"))
    assert registry.weights_dir() == tmp_path / "w"


def test_fetch_cli_downloads_and_reports_unreachable(server, monkeypatch, tmp_path, capsys):
    from langservo.cli import main

    monkeypatch.setenv("LANGSERVO_WEIGHTS", str(tmp_path))
    good = _file(server, hashlib.sha256(PAYLOAD).hexdigest())
    dead = WeightFile(name="dead.pt", url="http://127.0.0.1:9/dead.pt", sha256=None, what="unreachable")
    monkeypatch.setitem(registry.MODELS, "paper", (good, dead))
    assert main(["weights", "fetch", "paper", "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "dead.pt" in err and "http://127.0.0.1:9/dead.pt" in err and str(tmp_path) in err
    assert (tmp_path / "blob.bin").read_bytes() == PAYLOAD
    assert main(["weights", "list"]) == 0
    out = capsys.readouterr().out
    assert "present" in out and "missing" in out


def test_paper_model_offline_message(monkeypatch, tmp_path, capsys):
    from langservo.cli import main
    from langservo.pipeline.perception_setup import PerceptionSetupError, check_model_dir
    from langservo.segmentation import load_model

    monkeypatch.setenv("LANGSERVO_WEIGHTS", str(tmp_path))
    with pytest.raises(registry.WeightsMissingError) as info:
        load_model("paper")
    message = str(info.value)
    for f in registry.MODELS["paper"]:
        assert f.name in message and f.url in message
    assert str(tmp_path) in message and "langservo weights fetch paper" in message
    with pytest.raises(PerceptionSetupError, match="weights fetch paper"):
        check_model_dir("paper")
    from PIL import Image

    png = tmp_path / "photo.png"
    Image.new("RGB", (32, 24), (200, 180, 40)).save(png)
    assert main(["segment", str(png), "--prompt", "the lemon", "--model", "paper", "--out", str(tmp_path / "o")]) == 2
    assert "ViT-B-16.pt" in capsys.readouterr().err
