"""The LLM planner against a misbehaving server on 127.0.0.1 (issue 21 item 6): a byte dripped every
0.5 s, a body shorter than its Content-Length, a flood, 429/5xx with Retry-After, other 4xx."""

from __future__ import annotations

import json
import socketserver
import threading
import time

import pytest

from langservo.planning import LLMPlanner, LLMRequestError, LLMSettings, Plan
from langservo.tasktable import get_task

GOOD = json.dumps({"choices": [{"message": {"content": Plan.from_task_row(get_task("rg01")).to_json()}}]}).encode()


class FaultServer:
    """A raw HTTP server: each request path's first segment names the behaviour; it counts requests."""

    def __init__(self):
        self.counts: dict[str, int] = {}
        server = self

        class Handler(socketserver.StreamRequestHandler):
            def handle(self):
                head = b""
                while b"\r\n\r\n" not in head:
                    chunk = self.request.recv(65536)
                    if not chunk:
                        return
                    head += chunk
                header, _, rest = head.partition(b"\r\n\r\n")
                length = next((int(line.split(b":")[1]) for line in header.split(b"\r\n")
                               if line.lower().startswith(b"content-length:")), 0)
                while len(rest) < length:
                    rest += self.request.recv(65536)
                mode = header.split(b" ")[1].decode().strip("/").split("/")[0]
                n = server.counts[mode] = server.counts.get(mode, 0) + 1
                try:
                    getattr(server, f"_{mode.replace('-', '_')}")(self.wfile, n)
                except (BrokenPipeError, ConnectionResetError):
                    pass

        self.httpd = socketserver.ThreadingTCPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.port = self.httpd.server_address[1]
        threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True).start()

    @staticmethod
    def _reply(w, status: str, body: bytes, extra: str = "", length: int | None = None) -> None:
        w.write(f"HTTP/1.1 {status}\r\nContent-Type: application/json\r\nConnection: close\r\n"
                f"Content-Length: {len(body) if length is None else length}\r\n{extra}\r\n".encode() + body)

    def _ok(self, w, n):
        self._reply(w, "200 OK", GOOD)

    def _drip(self, w, n):  # headers at once, then one byte every 0.5 s
        w.write(f"HTTP/1.1 200 OK\r\nContent-Length: {len(GOOD)}\r\n\r\n".encode())
        for b in GOOD:
            w.write(bytes([b]))
            w.flush()
            time.sleep(0.5)

    def _short(self, w, n):  # promises more than it sends, then closes
        self._reply(w, "200 OK", GOOD[:20], length=len(GOOD))

    def _flood(self, w, n):  # no Content-Length: a body until the connection closes
        w.write(b"HTTP/1.1 200 OK\r\nConnection: close\r\n\r\n")
        for _ in range(64):
            w.write(b"x" * (1 << 20))

    def _huge(self, w, n):  # announces 400 MB
        w.write(f"HTTP/1.1 200 OK\r\nContent-Length: {400 << 20}\r\n\r\n".encode() + b"{")

    def _busy(self, w, n):  # 429 with Retry-After 1, then the answer
        if n == 1:
            self._reply(w, "429 Too Many Requests", b'{"error": "slow down"}', "Retry-After: 1\r\n")
        else:
            self._ok(w, n)

    def _down(self, w, n):  # 503 twice, then the answer
        if n <= 2:
            self._reply(w, "503 Service Unavailable", b'{"error": "warming up"}')
        else:
            self._ok(w, n)

    def _bad(self, w, n):
        self._reply(w, "400 Bad Request", b'{"error": "unknown field"}')

    def _garbage(self, w, n):  # not HTTP at all
        w.write(b"\x00\x01 hello\r\n\r\n")

    def close(self):
        self.httpd.shutdown()
        self.httpd.server_close()


@pytest.fixture()
def faults():
    s = FaultServer()
    yield s
    s.close()


def _planner(faults, mode, fallback=None, **kw):
    settings = LLMSettings.resolve(model="m", base_url=f"http://127.0.0.1:{faults.port}/{mode}/v1", env={}, **kw)
    return LLMPlanner(settings, fallback=fallback)


def test_a_drip_is_stopped_by_one_deadline_for_the_whole_request(faults):
    t0 = time.monotonic()
    with pytest.raises(LLMRequestError, match="within 1.5 s"):
        _planner(faults, "drip", timeout_s=1.5).plan("grasp the apple")
    assert time.monotonic() - t0 < 2.5  # each read alone came well within the timeout


@pytest.mark.parametrize("mode, message", [
    ("short", "closed the connection after 20 of"),
    ("flood", "more than the 4194304 byte limit"),
    ("huge", "announced a 419430400 byte answer"),
    ("garbage", "connection to .* failed"),
])
def test_transport_faults_are_request_errors_and_the_fallback_answers(faults, mode, message):
    with pytest.raises(LLMRequestError, match=message):
        _planner(faults, mode, timeout_s=10).plan("grasp the apple")
    plan = _planner(faults, mode, fallback="rules", timeout_s=10).plan("grasp the apple")
    assert plan.prompts.target == "the apple" and plan.origin.startswith("llm (fell back to rules")


def test_429_is_retried_after_retry_after(faults):
    t0 = time.monotonic()
    plan = _planner(faults, "busy", timeout_s=10).plan("grasp the apple")
    assert plan.origin == "llm:m" and faults.counts["busy"] == 2 and time.monotonic() - t0 >= 1.0


def test_5xx_is_retried_with_backoff_and_4xx_is_not(faults):
    assert _planner(faults, "down", timeout_s=10).plan("grasp the apple").origin == "llm:m"
    assert faults.counts["down"] == 3
    with pytest.raises(LLMRequestError, match="HTTP 400 Bad Request"):
        _planner(faults, "bad", timeout_s=10).plan("grasp the apple")
    assert faults.counts["bad"] == 1


def test_a_retry_after_past_the_deadline_is_not_waited_for(faults):
    t0 = time.monotonic()
    with pytest.raises(LLMRequestError, match="past the 0.5 s deadline"):
        _planner(faults, "busy", timeout_s=0.5).plan("grasp the apple")
    assert time.monotonic() - t0 < 0.5


def test_the_cli_fallback_works_on_a_cut_answer(faults, capsys):
    from langservo.cli import main

    code = main(["plan", "grasp the apple", "--planner", "llm", "--base-url",
                 f"http://127.0.0.1:{faults.port}/short/v1", "--timeout", "5", "--fallback", "rules"])
    captured = capsys.readouterr()
    assert code == 0 and "fell back to rules" in captured.err and json.loads(captured.out)["context"]
