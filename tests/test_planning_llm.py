"""LLM planner against a real chat-completions server on 127.0.0.1 (canned answers)."""

import base64
import io
import json
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
import pytest
from PIL import Image

from langservo.planning import LLMAnswerError, LLMConfigError, LLMError, LLMPlanner, LLMRequestError, LLMSettings, Plan
from langservo.tasktable import get_task


class ChatServer:
    """Answers POST /v1/chat/completions from a queue of (status, body-or-content, delay_s)."""

    def __init__(self):
        self.answers: list[tuple[int, object, float]] = []
        self.requests: list[dict] = []
        self.headers: list[dict] = []
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, *args):  # keep test output clean
                pass

            def do_POST(self):
                length = int(self.headers.get("Content-Length", 0))
                server.requests.append(json.loads(self.rfile.read(length)))
                server.headers.append(dict(self.headers))
                if self.path != "/v1/chat/completions":
                    status, payload, delay = 404, {"error": f"no route {self.path}"}, 0.0
                else:
                    status, payload, delay = (server.answers.pop(0) if server.answers
                                              else (500, {"error": "no answer queued"}, 0.0))
                time.sleep(delay)
                if isinstance(payload, str):  # message content
                    payload = {"id": "x", "object": "chat.completion",
                               "choices": [{"index": 0, "message": {"role": "assistant", "content": payload},
                                            "finish_reason": "stop"}]}
                body = payload if isinstance(payload, bytes) else json.dumps(payload).encode()
                try:
                    self.send_response(status)
                    self.send_header("Content-Type", "application/json")
                    self.send_header("Content-Length", str(len(body)))
                    self.end_headers()
                    self.wfile.write(body)
                except (BrokenPipeError, ConnectionResetError):  # the client timed out
                    pass

        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.httpd.daemon_threads = True
        self.base_url = f"http://127.0.0.1:{self.httpd.server_address[1]}/v1"
        self.thread = threading.Thread(target=self.httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)

    def queue(self, *answers):
        for a in answers:
            self.answers.append(a if isinstance(a, tuple) else (200, a, 0.0))


@pytest.fixture()
def server():
    s = ChatServer()
    s.thread.start()
    yield s
    s.httpd.shutdown()
    s.httpd.server_close()


def planner_for(server, **kw):
    fallback = kw.pop("fallback", None)
    settings = LLMSettings.resolve(model="test-model", base_url=server.base_url, api_key="sk-test", env={}, **kw)
    return LLMPlanner(settings, fallback=fallback)


GOOD = Plan.from_task_row(get_task("pp02")).to_json()


def test_valid_answer_with_image(server):
    server.queue(GOOD)
    image = np.zeros((12, 16, 3), np.uint8)
    image[2:5, 3:9] = (255, 0, 0)
    plan = planner_for(server).plan("put the lemon in the bowl", image)
    assert plan.context == "pick-and-place" and plan.prompts.carried == "the lemon"
    assert plan.origin == "llm:test-model"
    req, headers = server.requests[0], server.headers[0]
    assert req["model"] == "test-model" and req["response_format"] == {"type": "json_object"}
    assert headers["Authorization"] == "Bearer sk-test"
    assert req["messages"][0]["role"] == "system" and "p2l" in req["messages"][0]["content"]
    parts = req["messages"][1]["content"]
    assert "put the lemon in the bowl" in parts[0]["text"]
    url = parts[1]["image_url"]["url"]
    assert url.startswith("data:image/png;base64,")
    decoded = np.asarray(Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))))
    np.testing.assert_array_equal(decoded, image)


def test_retries_with_the_validation_error(server):
    bad_kind = json.loads(GOOD)
    bad_kind["grasp_constraints"] = [{"kind": "p3p"}]
    server.queue("Sure! Here is the plan: none", json.dumps(bad_kind), "```json\n" + GOOD + "\n```")
    plan = planner_for(server, max_retries=2).plan("put the lemon in the bowl")
    assert plan.place_kinds == {"p2p"}
    assert len(server.requests) == 3
    second, third = server.requests[1]["messages"], server.requests[2]["messages"]
    assert second[-2]["role"] == "assistant" and "no JSON object" in second[-1]["content"]
    assert "p3p" in third[-1]["content"] and "grasp_constraints[0]" in third[-1]["content"]


def test_gives_up_after_max_retries(server):
    server.queue('{"context": "pick-and-place"}', "not json {", '{"context": 1}')
    with pytest.raises(LLMAnswerError, match="no valid plan in 3 attempts"):
        planner_for(server, max_retries=2).plan("put the lemon in the bowl")
    assert len(server.requests) == 3


def test_http_500_is_a_clear_error(server):
    server.queue((500, {"error": {"message": "model overloaded"}}, 0.0))
    with pytest.raises(LLMRequestError, match=r"HTTP 500.*model overloaded"):
        planner_for(server, http_retries=0).plan("grasp the apple")


def test_wrong_response_shape(server):
    server.queue((200, {"result": "hello"}, 0.0), (200, b"<html>", 0.0))
    with pytest.raises(LLMRequestError, match="chat-completions format"):
        planner_for(server).plan("grasp the apple")
    with pytest.raises(LLMRequestError, match="chat-completions format"):
        planner_for(server).plan("grasp the apple")


def test_timeout(server):
    server.queue((200, GOOD, 1.5))
    start = time.monotonic()
    with pytest.raises(LLMRequestError, match="timeout"):
        planner_for(server, timeout_s=0.3).plan("grasp the apple")
    assert time.monotonic() - start < 1.4


def test_unreachable_server():
    settings = LLMSettings.resolve(base_url="http://127.0.0.1:9/v1", env={}, timeout_s=2)
    with pytest.raises(LLMRequestError, match="cannot reach|did not answer"):
        LLMPlanner(settings).plan("grasp the apple")


def test_fallback_to_rules(server):
    server.queue((500, {"error": "down"}, 0.0))
    plan = planner_for(server, fallback="rules", http_retries=0).plan("grasp the carrot")
    assert plan.grasp_kinds == {"p2l", "par"}
    assert plan.origin.startswith("llm (fell back to rules") and "HTTP 500" in plan.origin
    server.queue("garbage", "garbage")
    plan = planner_for(server, fallback="rules", max_retries=1).plan("open the drawer")
    assert plan.context == "pull-open"
    server.queue((500, {"error": "down"}, 0.0))
    with pytest.raises(LLMError, match="fallback could not plan it either"):
        planner_for(server, fallback="rules", http_retries=0).plan("dance a jig")


def test_settings_from_environment_and_missing_config():
    with pytest.raises(LLMConfigError, match="no LLM endpoint configured"):
        LLMSettings.resolve(env={})
    with pytest.raises(LLMConfigError, match="needs an API key"):
        LLMSettings.resolve(base_url="https://api.openai.com/v1", env={})
    s = LLMSettings.resolve(env={"OPENAI_API_KEY": "k"})
    assert s.base_url == "https://api.openai.com/v1" and s.model == "gpt-4o" and s.api_key == "k"
    s = LLMSettings.resolve(env={"LANGSERVO_LLM_BASE_URL": "http://localhost:11434/v1", "LANGSERVO_LLM_MODEL": "llava"})
    assert s.url == "http://localhost:11434/v1/chat/completions" and s.model == "llava" and s.api_key is None
    s = LLMSettings.resolve(model="m2", env={"OPENAI_BASE_URL": "http://h/v1/", "LANGSERVO_LLM_MODEL": "llava"})
    assert s.url == "http://h/v1/chat/completions" and s.model == "m2"
    with pytest.raises(LLMConfigError, match="http"):
        LLMSettings.resolve(base_url="localhost:8000", env={})
    with pytest.raises(LLMConfigError, match="fallback"):
        LLMPlanner(s, fallback="magic")


# ---------------------------------------------------------------------------- CLI and evaluation over HTTP
def test_cli_plan_with_llm_and_image(server, tmp_path, capsys, monkeypatch):
    from langservo.cli import main

    for var in ("OPENAI_API_KEY", "OPENAI_BASE_URL", "LANGSERVO_LLM_BASE_URL", "LANGSERVO_LLM_MODEL"):
        monkeypatch.delenv(var, raising=False)
    image = tmp_path / "first.png"
    Image.fromarray(np.full((8, 8, 3), 200, np.uint8)).save(image)
    server.queue(GOOD)
    rc = main(["plan", "put the lemon in the bowl", "--planner", "llm", "--image", str(image),
               "--base-url", server.base_url, "--model", "cli-model", "--api-key", "k"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["prompts"] == {"carried": "the lemon", "target": "the bowl"}
    assert server.requests[-1]["model"] == "cli-model"
    assert server.requests[-1]["messages"][1]["content"][1]["image_url"]["url"].startswith("data:image/png;base64,")

    # environment variables instead of options; the endpoint fails and the rule planner answers
    monkeypatch.setenv("LANGSERVO_LLM_BASE_URL", server.base_url)
    monkeypatch.setenv("LANGSERVO_LLM_MODEL", "env-model")
    server.queue((500, {"error": "boom"}, 0.0))
    rc = main(["plan", "grasp the banana", "--planner", "llm", "--fallback", "rules", "--no-json-mode"])
    captured = capsys.readouterr()
    assert rc == 0 and "fell back to rules" in captured.err
    assert {c["kind"] for c in json.loads(captured.out)["grasp_constraints"]} == {"p2p", "par"}
    assert server.requests[-1]["model"] == "env-model" and "response_format" not in server.requests[-1]

    server.queue((500, {"error": "boom"}, 0.0))
    assert main(["plan", "grasp the banana", "--planner", "llm"]) == 1
    assert "HTTP 500" in capsys.readouterr().err


def test_cli_llm_without_configuration(capsys, monkeypatch):
    from langservo.cli import main

    for var in ("OPENAI_API_KEY", "OPENAI_BASE_URL", "LANGSERVO_LLM_BASE_URL", "LANGSERVO_LLM_MODEL"):
        monkeypatch.delenv(var, raising=False)
    assert main(["plan", "grasp the apple", "--planner", "llm"]) == 1
    assert "no LLM endpoint configured" in capsys.readouterr().err
    assert main(["plan-eval", "--planner", "llm"]) == 1
    assert "no LLM endpoint configured" in capsys.readouterr().err


def test_plan_eval_with_llm_planner(server):
    from langservo.planning import plan_eval

    rows = [get_task("pp02"), get_task("pp01"), get_task("rg01")]
    server.queue(GOOD, GOOD, GOOD)  # always "lemon into bowl": right constraints for pp01/pp02 only
    report = plan_eval(planner_for(server), tasks=rows, reworded=[])
    assert report.accuracy == pytest.approx(2 / 3)
    assert [t.correct for t in report.tasks] == [True, True, False]
    assert report.tasks[1].prompts_match is False  # strawberry row got the lemon prompt
    assert report.reworded_accuracy is None
    assert {r.table_row: r.accuracy for r in report.rows} == {6: 1.0, 1: 0.0}


def test_content_parts_answer_and_make_planner(server, monkeypatch):
    from langservo.planning import RulePlanner, make_planner

    server.queue((200, {"choices": [{"message": {"role": "assistant",
                                                 "content": [{"type": "text", "text": GOOD}]}}]}, 0.0))
    assert planner_for(server).plan("put the lemon in the bowl").context == "pick-and-place"
    assert isinstance(make_planner("rules"), RulePlanner)
    for var in ("OPENAI_API_KEY", "OPENAI_BASE_URL", "LANGSERVO_LLM_BASE_URL", "LANGSERVO_LLM_MODEL"):
        monkeypatch.delenv(var, raising=False)
    with pytest.raises(LLMConfigError):
        make_planner("llm")
    assert make_planner("llm", base_url=server.base_url, fallback="rules").fallback == "rules"
    with pytest.raises(ValueError, match="unknown planner"):
        make_planner("oracle")
