"""The LLM planner: the paper's GPT-4o baseline, over any OpenAI-compatible endpoint.

Sends the first image (PNG, base64 data URL) and the task text to ``POST {base_url}/chat/completions``
(the OpenAI API, or a local server such as vLLM or Ollama's ``/v1``), asks for one JSON object that
matches the `Plan` schema, validates it and, when it is not valid, asks again with the validation
error (up to `max_retries` times). One deadline covers a whole request; HTTP 429/5xx are asked again
after Retry-After or a backoff. Timeouts, transport faults, oversize answers and HTTP errors raise
`LLMRequestError` with the URL and the server's message; with ``fallback="rules"`` the rule planner
answers instead.

Settings come from the options first, then the environment:
model ``LANGSERVO_LLM_MODEL`` (default "gpt-4o", the paper's), base URL ``LANGSERVO_LLM_BASE_URL`` or
``OPENAI_BASE_URL`` (default the OpenAI API when an API key is set), API key ``OPENAI_API_KEY``
(optional for local servers). Only the standard library is used (http.client).
"""

from __future__ import annotations

import base64
import email.utils
import http.client
import io
import json
import logging
import os
import re
import socket
import time
import urllib.parse
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from langservo.geometry.spec import CONSTRAINT_KINDS
from langservo.planning.plan import CONTEXT_PRIMITIVES, Plan, PlanValidationError, check_instruction
from langservo.planning.rules import RulePlanner
from langservo.tasktable import CONTEXTS

log = logging.getLogger(__name__)

OPENAI_BASE_URL = "https://api.openai.com/v1"
DEFAULT_MODEL = "gpt-4o"
FALLBACKS: tuple[str, ...] = ("rules",)


class LLMError(RuntimeError):
    """Base class of the LLM planner's errors."""


class LLMConfigError(LLMError):
    """No endpoint, key or model configured (or a bad option)."""


class LLMRequestError(LLMError):
    """The endpoint could not be reached, timed out, or answered with an HTTP error / unknown shape."""


class LLMAnswerError(LLMError):
    """The model kept answering with something that is not a valid plan."""


@dataclass(frozen=True)
class LLMSettings:
    """Resolved endpoint settings. Build with `LLMSettings.resolve(...)` to read the environment."""

    model: str
    base_url: str
    api_key: str | None = None
    timeout_s: float = 60.0
    max_retries: int = 2  # extra attempts after an invalid answer
    temperature: float = 0.0
    max_tokens: int = 600
    json_mode: bool = True  # send response_format={"type": "json_object"} (OpenAI, vLLM, Ollama support it)
    http_retries: int = 3  # re-asks after HTTP 429 / 5xx, within the same deadline
    max_answer_bytes: int = 4 << 20  # a plan is a few hundred bytes; a larger answer is a fault

    def __post_init__(self) -> None:
        if not self.base_url.startswith(("http://", "https://")):
            raise LLMConfigError(f"base URL {self.base_url!r} must start with http:// or https://")
        if self.timeout_s <= 0:
            raise LLMConfigError(f"timeout must be positive, got {self.timeout_s}")
        if self.max_retries < 0:
            raise LLMConfigError(f"max_retries must be >= 0, got {self.max_retries}")
        if self.http_retries < 0:
            raise LLMConfigError(f"http_retries must be >= 0, got {self.http_retries}")
        if self.max_answer_bytes < 1024:
            raise LLMConfigError(f"max_answer_bytes must be >= 1024, got {self.max_answer_bytes}")

    @property
    def url(self) -> str:
        return self.base_url.rstrip("/") + "/chat/completions"

    @classmethod
    def resolve(
        cls,
        model: str | None = None,
        base_url: str | None = None,
        api_key: str | None = None,
        env: Mapping[str, str] | None = None,
        **options: Any,
    ) -> "LLMSettings":
        """Options first, then environment variables; `LLMConfigError` when no endpoint is known."""
        env = os.environ if env is None else env
        api_key = api_key or env.get("OPENAI_API_KEY") or None
        base_url = base_url or env.get("LANGSERVO_LLM_BASE_URL") or env.get("OPENAI_BASE_URL") or None
        if base_url is None:
            if api_key is None:
                raise LLMConfigError(
                    "no LLM endpoint configured: pass --base-url (or set LANGSERVO_LLM_BASE_URL) for a local "
                    "OpenAI-compatible server such as vLLM or Ollama (http://localhost:11434/v1), or set "
                    "OPENAI_API_KEY (or --api-key) to use the OpenAI API; or use --planner rules"
                )
            base_url = OPENAI_BASE_URL
        if base_url.rstrip("/") == OPENAI_BASE_URL and api_key is None:
            raise LLMConfigError("the OpenAI API needs an API key: set OPENAI_API_KEY or pass --api-key")
        model = model or env.get("LANGSERVO_LLM_MODEL") or DEFAULT_MODEL
        return cls(model=model, base_url=base_url, api_key=api_key, **options)


# ---------------------------------------------------------------------------- prompt
def system_prompt() -> str:
    """Instructions for the model: the task, the constraint vocabulary and the JSON schema."""
    primitives = ", ".join(f"{c} -> {p}" for c, p in CONTEXT_PRIMITIVES.items())
    return f"""You plan eye-in-hand visual servoing for a robot arm from a camera image and a task text.
Choose the manipulation context, the referring prompts for a segmentation model, and the geometric
constraints between image features that the controller must drive to zero.

Contexts: {", ".join(CONTEXTS)}.
- reach-and-grasp and pull-open: object-gripper interaction. prompts.carried is null; prompts.target
  names the object (or the handle) to grasp. Only grasp_constraints (gripper -> target).
- pick-and-place and grasp-and-pour: object-object interaction. prompts.carried names the object to
  pick up and carry (for pouring: the vessel, e.g. "the pepper bottle"); prompts.target names where it
  goes. grasp_constraints (gripper -> carried object) and place_constraints (carried object -> target).

Constraints ({", ".join(CONSTRAINT_KINDS)}), from points and lines that PCA extracts from the saliency maps:
- p2p: point to point (centre onto centre). p2l: point onto a line (anywhere along an axis).
- l2l: line onto line (both endpoints). par: lines parallel (align orientation).
Round or compact objects: p2p. Elongated objects (pens, cutlery, tool handles): p2p and par.
Bottles: p2l. Handles of doors: l2l and p2p; drawer handles: p2l and p2p.

Primitives (the motion that finishes the task): {primitives}.

Answer with ONE JSON object and nothing else, exactly with these keys:
{{"context": "<context>",
 "interaction": "object-gripper" | "object-object",
 "prompts": {{"carried": "<phrase>" | null, "target": "<phrase>"}},
 "grasp_constraints": [{{"kind": "<kind>", "source": "gripper", "target": "target"}}, ...],
 "place_constraints": [{{"kind": "<kind>", "source": "carried", "target": "target"}}, ...],
 "primitive": "<primitive>"}}
Prompts are short referring expressions starting with "the", e.g. "the red marker pen"."""


def encode_image(image: Any) -> str:
    """A PNG data URL of an image: (H,W,3) / (H,W) uint8 array, a PIL image, or a file path."""
    from PIL import Image

    from langservo.imagefile import open_rgb, to_rgb8

    if isinstance(image, (str, Path)):
        pil = open_rgb(image)  # 16-bit scaled to 8, a pixel-count limit, ImageFileError for a non-image
    elif isinstance(image, Image.Image):
        pil = image if image.mode in ("RGB", "RGBA", "L") else to_rgb8(image)
    else:
        arr = np.asarray(image)
        if arr.ndim not in (2, 3) or (arr.ndim == 3 and arr.shape[2] not in (3, 4)):
            raise ValueError(f"image must be (H,W), (H,W,3) or (H,W,4), got shape {arr.shape}")
        if arr.dtype != np.uint8:
            if np.issubdtype(arr.dtype, np.floating) and arr.size and 0.0 <= arr.min() and arr.max() <= 1.0:
                arr = (arr * 255.0 + 0.5).astype(np.uint8)  # float images in [0, 1]
            else:
                raise ValueError(f"image must be uint8 (or float in [0, 1]), got {arr.dtype}")
        pil = Image.fromarray(arr)
    if pil.mode not in ("RGB", "RGBA", "L"):
        pil = pil.convert("RGB")
    buf = io.BytesIO()
    pil.save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def user_message(text: str, image: Any = None) -> dict[str, Any]:
    content: list[dict[str, Any]] = [{"type": "text", "text": f"Task: {text}\nAnswer with the plan JSON."}]
    if image is not None:
        content.append({"type": "image_url", "image_url": {"url": encode_image(image)}})
    return {"role": "user", "content": content}


def extract_json(content: str) -> Any:
    """The JSON object in a model answer: bare, inside ``` fences, or the outermost {...}."""
    text = content.strip()
    fence = re.search(r"```(?:json)?\s*(.*?)```", text, re.DOTALL)
    if fence:
        text = fence.group(1).strip()
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        pass
    start, end = text.find("{"), text.rfind("}")
    if start != -1 and end > start:
        try:
            return json.loads(text[start : end + 1])
        except json.JSONDecodeError as exc:
            raise PlanValidationError("plan", f"answer is not valid JSON ({exc.msg})") from None
    raise PlanValidationError("plan", "answer contains no JSON object")


# ---------------------------------------------------------------------------- transport
RETRY_STATUS = frozenset({429, 500, 502, 503, 504})  # busy or failing servers: ask again after a pause
MAX_BACKOFF_S = 8.0


@dataclass(frozen=True)
class _Answer:
    status: int
    reason: str
    retry_after: str | None
    body: bytes


def _remaining(deadline: float, settings: LLMSettings) -> float:
    left = deadline - time.monotonic()
    if left <= 0:
        raise LLMRequestError(f"{settings.url} did not answer within {settings.timeout_s:g} s (timeout of the whole "
                              "request, retries included); raise --timeout or check the server")
    return left


def _read_capped(response: http.client.HTTPResponse, sock: Any, deadline: float, settings: LLMSettings) -> bytes:
    """The body, read in chunks under the request's deadline and size cap (a drip or a flood stops)."""
    cap = settings.max_answer_bytes
    length = response.getheader("Content-Length")
    expected = int(length) if length and length.strip().isdigit() else None
    if expected is not None and expected > cap:
        raise LLMRequestError(f"{settings.url} announced a {expected} byte answer, over the {cap} byte limit")
    chunks: list[bytes] = []
    size = 0
    while True:
        if sock is not None:
            sock.settimeout(_remaining(deadline, settings))
        chunk = response.read1(65536)
        if not chunk:
            break
        size += len(chunk)
        if size > cap:
            raise LLMRequestError(f"{settings.url} sent more than the {cap} byte limit of an answer")
        chunks.append(chunk)
    if expected is not None and size < expected:
        raise LLMRequestError(f"{settings.url} closed the connection after {size} of {expected} bytes (a cut answer)")
    return b"".join(chunks)


def _post_once(settings: LLMSettings, payload: bytes, headers: dict[str, str], deadline: float) -> _Answer:
    """One HTTP POST under `deadline`; transport failures of any kind raise `LLMRequestError`."""
    parts = urllib.parse.urlsplit(settings.url)
    kind = http.client.HTTPSConnection if parts.scheme == "https" else http.client.HTTPConnection
    conn = kind(parts.hostname or "", parts.port, timeout=_remaining(deadline, settings))
    path = parts.path + (f"?{parts.query}" if parts.query else "")
    try:
        conn.request("POST", path or "/", body=payload, headers=headers)
        conn.sock.settimeout(_remaining(deadline, settings))
        response = conn.getresponse()
        body = _read_capped(response, conn.sock, deadline, settings)
        return _Answer(response.status, response.reason, response.getheader("Retry-After"), body)
    except (TimeoutError, socket.timeout):
        raise LLMRequestError(f"{settings.url} did not answer within {settings.timeout_s:g} s (timeout of the whole "
                              "request); raise --timeout or check the server") from None
    except ConnectionRefusedError as exc:
        raise LLMRequestError(f"cannot reach {settings.url}: {exc}; is the server running and the URL right?") from None
    except (http.client.HTTPException, OSError) as exc:  # resets, cut answers, bad status lines, DNS, TLS
        raise LLMRequestError(f"connection to {settings.url} failed: {type(exc).__name__}: {exc}") from None
    finally:
        conn.close()


def _retry_wait(answer: _Answer, attempt: int) -> float:
    """Seconds to wait before asking again: the server's Retry-After (seconds or an HTTP date), else
    exponential backoff from 0.5 s."""
    if answer.retry_after:
        value = answer.retry_after.strip()
        if value.isdigit():
            return float(value)
        try:
            when = email.utils.parsedate_to_datetime(value)
            return max(0.0, when.timestamp() - time.time())
        except (TypeError, ValueError):
            pass
    return min(MAX_BACKOFF_S, 0.5 * 2**attempt)


def _http_error(settings: LLMSettings, answer: _Answer) -> LLMRequestError:
    detail = answer.body.decode("utf-8", "replace")[:500].strip()
    return LLMRequestError(
        f"{settings.url} answered HTTP {answer.status} {answer.reason}: {detail or '(no body)'}"
        + (" (check --api-key / OPENAI_API_KEY)" if answer.status in (401, 403) else "")
        + (f" (is the model {settings.model!r} served there? set --model)" if answer.status == 404 else "")
    )


def post_chat(settings: LLMSettings, messages: list[dict[str, Any]]) -> str:
    """One chat-completions call; the first choice's message content. `LLMRequestError` on failure.

    One deadline (`timeout_s`) covers the whole call, retries included; HTTP 429 and 5xx are asked again
    (up to `http_retries` times, after Retry-After or a backoff that fits the deadline); other 4xx are not.
    """
    body: dict[str, Any] = {
        "model": settings.model,
        "messages": messages,
        "temperature": settings.temperature,
        "max_tokens": settings.max_tokens,
    }
    if settings.json_mode:
        body["response_format"] = {"type": "json_object"}
    headers = {"Content-Type": "application/json", "Accept": "application/json"}
    if settings.api_key:
        headers["Authorization"] = f"Bearer {settings.api_key}"
    payload = json.dumps(body).encode("utf-8")
    deadline = time.monotonic() + settings.timeout_s
    for attempt in range(settings.http_retries + 1):
        answer = _post_once(settings, payload, headers, deadline)
        if answer.status < 300:
            break
        if answer.status not in RETRY_STATUS or attempt == settings.http_retries:
            raise _http_error(settings, answer)
        wait = _retry_wait(answer, attempt)
        if wait >= deadline - time.monotonic():
            raise LLMRequestError(f"{_http_error(settings, answer)}; asked to retry in {wait:g} s, past the "
                                  f"{settings.timeout_s:g} s deadline")
        log.warning("%s answered HTTP %d; asking again in %.1f s", settings.url, answer.status, wait)
        time.sleep(wait)
    return _content(settings, answer.body)


def _content(settings: LLMSettings, raw: bytes) -> str:
    """choices[0].message.content of a chat-completions answer."""
    try:
        data = json.loads(raw)
        content = data["choices"][0]["message"]["content"]
    except (ValueError, KeyError, IndexError, TypeError):
        raise LLMRequestError(
            f"{settings.url} did not answer in the chat-completions format (no choices[0].message.content): "
            f"{raw[:300].decode('utf-8', 'replace')!r}"
        ) from None
    if isinstance(content, list):  # content parts
        content = "".join(p.get("text", "") for p in content if isinstance(p, dict))
    if not isinstance(content, str):
        raise LLMRequestError(f"{settings.url} answered with non-text content: {content!r:.200}")
    return content


# ---------------------------------------------------------------------------- planner
@dataclass(frozen=True)
class LLMPlanner:
    """`LLMPlanner(LLMSettings.resolve(...)).plan(text, image)` -> Plan.

    fallback: "rules" to answer with `RulePlanner` when the endpoint fails or never gives a valid plan
    (the plan's `origin` then says so and a warning is logged); None to raise.
    """

    settings: LLMSettings
    fallback: str | None = None
    rules: RulePlanner = field(default_factory=RulePlanner)
    name: str = "llm"

    def __post_init__(self) -> None:
        if self.fallback not in (None, *FALLBACKS):
            raise LLMConfigError(f"unknown fallback {self.fallback!r}; expected one of {', '.join(FALLBACKS)} or none")

    @classmethod
    def from_options(cls, fallback: str | None = None, **options: Any) -> "LLMPlanner":
        """Resolve settings from options + environment (see `LLMSettings.resolve`)."""
        return cls(LLMSettings.resolve(**options), fallback=fallback)

    def plan(self, text: str, image: Any = None) -> Plan:
        try:
            return self.ask(text, image)
        except (LLMRequestError, LLMAnswerError) as exc:
            if self.fallback != "rules":
                raise
            log.warning("LLM planner failed (%s); falling back to the rule planner", exc)
            try:
                plan = self.rules.plan(text)
            except ValueError as rule_exc:
                raise LLMError(f"{exc}\nThe rule planner fallback could not plan it either: {rule_exc}") from None
            plan.origin = f"llm (fell back to rules: {exc})"
            return plan

    def ask(self, text: str, image: Any = None) -> Plan:
        """Query the model, retrying with the validation error; no fallback."""
        text = check_instruction(text)
        messages: list[dict[str, Any]] = [
            {"role": "system", "content": system_prompt()},
            user_message(text.strip(), image),
        ]
        errors: list[str] = []
        for _attempt in range(self.settings.max_retries + 1):
            content = post_chat(self.settings, messages)
            try:
                return Plan.from_dict(extract_json(content), origin=f"llm:{self.settings.model}")
            except PlanValidationError as exc:
                errors.append(str(exc))
                messages += [
                    {"role": "assistant", "content": content},
                    {"role": "user", "content": f"That answer is not a valid plan: {exc}. "
                                                "Reply with only the corrected JSON object."},
                ]
        raise LLMAnswerError(
            f"{self.settings.model} at {self.settings.base_url} gave no valid plan in {len(errors)} attempts; "
            f"last error: {errors[-1]}"
        )
