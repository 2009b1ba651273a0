"""What this machine's CPU is and can do: its name (recorded with suite runs) and whether it multiplies bf16
in hardware (whether bf16 autocast speeds training and inference up or slows them down)."""

from __future__ import annotations

import platform
from collections.abc import Mapping
from pathlib import Path
from typing import Any


def cpu_has_native_bf16(capabilities: Mapping[str, Any] | None = None) -> bool:
    """Whether this CPU multiplies bf16 in hardware (x86 AMX-BF16 or AVX512-BF16, Arm BF16).

    Without it oneDNN emulates bf16 and autocast makes training and the servo loop slower, not faster
    (`bench/train.py`, `bench/servo.py`; figures in docs/status.md).
    ``capabilities``: ``torch.cpu.get_capabilities()`` (the default) or a stand-in for tests."""
    if capabilities is None:
        import torch

        get = getattr(torch.cpu, "get_capabilities", None)
        if get is not None:
            capabilities = get()
        else:  # older torch: its private x86 probes (absent ones count as no)
            probe = {k: getattr(torch.cpu, f"_is_{k}_supported", lambda: False) for k in ("amx_tile", "avx512_bf16")}
            capabilities = {"amx_bf16": probe["amx_tile"](), "avx512_bf16": probe["avx512_bf16"]()}
    return any(bool(capabilities.get(k, False)) for k in ("amx_bf16", "avx512_bf16", "bf16", "sve_bf16"))


def bf16_is_fast(device: Any, capabilities: Mapping[str, Any] | None = None) -> bool:
    """Whether bf16 autocast pays on ``device`` (a torch.device or its name): a CUDA device that supports
    bf16, or a CPU with native bf16 (`cpu_has_native_bf16`; ``capabilities`` as there)."""
    import torch

    if torch.device(device).type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    return cpu_has_native_bf16(capabilities)


def cpu_name() -> str:
    """The CPU's model name (Linux: /proc/cpuinfo), else what `platform` knows. Recorded with each suite run:
    the same commit and seed gave other outcomes on another CPU (float rounding differs, and physics and the
    servo loop amplify it)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"
