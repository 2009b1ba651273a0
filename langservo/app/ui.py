"""The Gradio page: Segment, Plan and Run tabs over `langservo.app.core` / `runs`.

Only layout and wiring live here. Per-session results are in `gr.State` (Gradio gives each browser
session its own copy) and every request writes into its own folder (`Workspace`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gradio as gr
from PIL import Image

from langservo.app import core
from langservo.app.runs import IMAGE_SIZES, PERCEPTIONS, RunJob, RunOptions, suite_choices, task_text_from
from langservo.app.samples import samples
from langservo.app.workspace import Workspace
from langservo.geometry import CONSTRAINT_KINDS

_JOBS: dict[str, RunJob] = {}  # the running job of each browser session, for its cancel button
POLL_S = 0.5


def _error(exc: Exception) -> str:
    return f"**Error:** {exc}"


def _png(array: Any, path: Path) -> str:
    Image.fromarray(array).save(path)
    return str(path)


# --- Segment ---------------------------------------------------------------------------------
def _pick_upload(file: str | None) -> tuple[Any, str | None, str]:
    if file is None:
        return None, None, ""
    try:
        return core.read_image(file), file, ""
    except core.AppError as exc:
        return None, None, _error(exc)


def _pick_sample(name: str | None) -> tuple[Any, str | None, str, str]:
    sample = next((s for s in samples() if s.name == name), None)
    if sample is None:
        return None, None, "", ""
    return core.read_image(sample.path), str(sample.path), "\n".join(sample.phrases), ""


def _segment(path: str | None, phrases_text: str, model: str, workspace: Workspace) -> tuple:
    empty = gr.update(choices=[], value=None)
    try:
        rgb = core.read_image(path)
        phrases = core.parse_phrases(phrases_text)
        seg = core.segment(rgb, phrases, model)
    except core.AppError as exc:
        return None, _error(exc), [], None, empty, empty
    folder = workspace.new_folder("segment")
    items = []
    for k, phrase in enumerate(phrases):
        items.append((_png(core.saliency_image(seg.maps[k]), folder / f"saliency{k}.png"), f"saliency: {phrase}"))
        items.append((_png(seg.mask(k).astype("uint8") * 255, folder / f"mask{k}.png"), f"mask: {phrase}"))
        items.append((_png(core.features_image(seg, k), folder / f"features{k}.png"), f"features: {phrase}"))
    masks = [str(p) for p in core.save_masks(seg, folder / "masks")]
    text = "\n".join(f"- {core.feature_summary(seg, k)}" for k in range(len(phrases)))
    sources = gr.update(choices=[core.GRIPPER, *phrases], value=core.GRIPPER)
    targets = gr.update(choices=phrases, value=phrases[0])
    return seg, text, items, masks, sources, targets


def _constraint(seg: core.Segmentation | None, kind: str, first: str, second: str, workspace: Workspace) -> tuple:
    if seg is None:
        return None, _error("segment an image first")
    try:
        image, text = core.constraint_image(seg, kind, first, second)
    except (core.AppError, ValueError) as exc:
        return None, _error(exc)
    return _png(image, workspace.new_folder("constraint") / f"{kind}.png"), text


def _segment_tab(workspace: Workspace) -> None:
    seg_state = gr.State(None)
    path_state = gr.State(None)
    with gr.Row():
        with gr.Column():
            upload = gr.File(label=f"Upload an image (PNG/JPEG, up to {core.MAX_UPLOAD_MB} MB)",
                             file_types=[".png", ".jpg", ".jpeg", ".bmp", ".webp"], elem_id="seg-upload")
            sample = gr.Dropdown([s.name for s in samples()], value=None, label="or a sample eye-in-hand frame",
                                 elem_id="seg-sample")
            preview = gr.Image(label="image", interactive=False, elem_id="seg-preview")
        with gr.Column():
            phrases = gr.Textbox(label="phrases (one per line)", lines=3, placeholder="the lemon",
                                 elem_id="seg-phrases")
            model = gr.Dropdown(core.model_choices(), value=core.BUILTIN, allow_custom_value=True,
                                label="model (or a checkpoint folder on the server)", elem_id="seg-model")
            run = gr.Button("Segment", variant="primary", elem_id="seg-run")
            message = gr.Markdown(elem_id="seg-message")
    gallery = gr.Gallery(label="saliency, thresholded mask, PCA point and principal line", columns=3,
                         elem_id="seg-gallery")
    masks = gr.File(label="masks (PNG)", file_count="multiple", elem_id="seg-masks")
    with gr.Row():
        kind = gr.Radio(list(CONSTRAINT_KINDS), value="p2p", label="constraint", elem_id="con-kind")
        source = gr.Dropdown([], label="from", elem_id="con-source")
        target = gr.Dropdown([], label="to", elem_id="con-target")
        draw = gr.Button("Draw constraint", elem_id="con-run")
    with gr.Row():
        con_image = gr.Image(label="constraint error", interactive=False, elem_id="con-image")
        con_text = gr.Markdown(elem_id="con-text")

    upload.change(_pick_upload, upload, [preview, path_state, message])
    sample.change(_pick_sample, sample, [preview, path_state, phrases, message])
    run.click(lambda p, t, m: _segment(p, t, m, workspace), [path_state, phrases, model],
              [seg_state, message, gallery, masks, source, target])
    draw.click(lambda s, k, a, b: _constraint(s, k, a, b, workspace), [seg_state, kind, source, target],
               [con_image, con_text])


# --- Plan ------------------------------------------------------------------------------------
def _plan(text: str, planner: str, base_url: str, model: str, api_key: str) -> tuple[str, Any]:
    try:
        plan = core.plan_instruction(text, planner, base_url, model, api_key)
    except core.AppError as exc:
        return _error(exc), None
    return core.plan_summary(plan), plan.to_dict()


def _plan_tab() -> None:
    text = gr.Textbox(label="instruction", placeholder="put the lemon in the bowl", elem_id="plan-text")
    planner = gr.Radio(["rules", "llm"], value="rules", label="planner", elem_id="plan-planner")
    with gr.Accordion("OpenAI-compatible endpoint (planner llm; empty fields use LANGSERVO_LLM_* / OPENAI_*)",
                      open=False):
        base_url = gr.Textbox(label="base URL", placeholder="http://localhost:11434/v1")
        model = gr.Textbox(label="model", placeholder="gpt-4o")
        api_key = gr.Textbox(label="API key", type="password")
    go = gr.Button("Plan", variant="primary", elem_id="plan-run")
    summary = gr.Markdown(elem_id="plan-summary")
    as_json = gr.JSON(label="plan (JSON, as `langservo plan` prints it)", elem_id="plan-json")
    go.click(_plan, [text, planner, base_url, model, api_key], [summary, as_json])
    text.submit(_plan, [text, planner, base_url, model, api_key], [summary, as_json])


# --- Run -------------------------------------------------------------------------------------
def _run(choice: str, typed: str, perception: str, seed: float, view: str, size: str, model: str,
         workspace: Workspace, request: gr.Request):  # noqa: ANN202 - a generator of page updates
    try:
        text = task_text_from(choice, typed)
        model_arg = core.model_argument(model) if perception == "model" else None
        options = RunOptions(perception, model_arg, int(seed or 0), None if view == "random" else view, int(size))
    except core.AppError as exc:
        yield _error(exc), None, None, [], _error(exc)
        return
    job = RunJob(text, options, workspace.new_folder("run")).start()
    key = request.session_hash or ""
    _JOBS[key] = job
    try:
        shown = None
        while not job.wait(POLL_S):
            status, frame = job.progress()
            if status != shown:  # a new iteration: send its frame (each one is encoded and sent)
                shown = status
                yield status, frame, None, [], f"running {text!r} ..."
        status, frame = job.progress()
        outputs = (job.record or {}).get("outputs", {})
        yield status, frame, outputs.get("video"), outputs.get("plots", []), job.outcome()
    finally:
        job.cancel()  # a closed page (or Gradio's own cancel) stops the simulation too
        if _JOBS.get(key) is job:
            del _JOBS[key]


def _cancel(request: gr.Request) -> str:
    job = _JOBS.get(request.session_hash or "")
    if job is None:
        return "nothing is running"
    job.cancel()
    return "cancelling: the run stops at its next control iteration"


def _run_tab(workspace: Workspace) -> None:
    with gr.Row():
        task = gr.Dropdown(suite_choices(), value=suite_choices()[0], label="suite task", elem_id="run-task")
        typed = gr.Textbox(label="or an instruction in words", placeholder="put the lemon in the bowl",
                           elem_id="run-typed")
    with gr.Row():
        perception = gr.Radio(list(PERCEPTIONS), value="oracle", label="perception", elem_id="run-perception")
        seed = gr.Number(0, precision=0, label="seed", elem_id="run-seed")
        view = gr.Radio(["top", "front", "random"], value="top", label="start view", elem_id="run-view")
        size = gr.Dropdown([str(s) for s in IMAGE_SIZES], value=str(IMAGE_SIZES[0]), label="camera px",
                           elem_id="run-size")
        model = gr.Dropdown(core.model_choices(), value=core.BUILTIN, allow_custom_value=True,
                            label="model (perception model)", elem_id="run-model")
    with gr.Row():
        go = gr.Button("Run in the simulator", variant="primary", elem_id="run-go")
        stop = gr.Button("Cancel", variant="stop", elem_id="run-cancel")
    with gr.Row():
        status = gr.Textbox(label="progress", lines=4, interactive=False, elem_id="run-status")
        live = gr.Image(label="eye-in-hand with overlays | third-person view", interactive=False, elem_id="run-live")
    outcome = gr.Markdown(elem_id="run-outcome")
    with gr.Row():
        video = gr.Video(label="video: eye-in-hand with overlays beside a third-person view", height=360,
                         elem_id="run-video")
        plots = gr.Gallery(label="error and Jacobian condition per stage", columns=1, height="auto",
                           object_fit="contain", elem_id="run-plots")
    def run(choice, typed, perception, seed, view, size, model, request: gr.Request):  # noqa: ANN001, ANN202
        yield from _run(choice, typed, perception, seed, view, size, model, workspace, request)

    go.click(run,
             [task, typed, perception, seed, view, size, model], [status, live, video, plots, outcome])
    stop.click(_cancel, None, status)


def build_app(workspace: Workspace | None = None) -> gr.Blocks:
    """The page (not launched)."""
    workspace = workspace or Workspace()
    with gr.Blocks(title="langservo", delete_cache=(1800, 7200)) as demo:
        gr.Markdown("# langservo\nReferring segmentation, geometric constraints and visual servoing, from words.")
        with gr.Tab("Segment", elem_id="tab-segment"):
            _segment_tab(workspace)
        with gr.Tab("Plan", elem_id="tab-plan"):
            _plan_tab()
        with gr.Tab("Run", elem_id="tab-run"):
            _run_tab(workspace)
    demo.workspace = workspace  # type: ignore[attr-defined]
    return demo
