"""DistributedDataParallel on CPU: two real processes (gloo), a tiny model, two steps."""

from __future__ import annotations

import socket
import sys
from pathlib import Path

import pytest
import safetensors.torch
import torch
import torch.multiprocessing as mp
from fixtures.builders import make_sim


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.e2e
@pytest.mark.parametrize("prompts_per_image", [1, 3])
def test_two_cpu_processes_keep_identical_parameters(tmp_path, prompts_per_image):
    from fixtures.ddp_worker import run_rank

    root = make_sim(tmp_path / "sim", size=32, n=10)
    results = tmp_path / "results"
    results.mkdir()
    # spawned children import the fixtures package from the tests folder
    sys.path.insert(0, str(Path(__file__).parent))
    mp.spawn(run_rank, args=(2, _free_port(), str(root), str(tmp_path / "run"), str(results), prompts_per_image),
             nprocs=2, join=True)
    counts = {int((results / f"samples{r}.txt").read_text()) for r in (0, 1)}
    assert len(counts) == 1  # both ranks count the tasks of all ranks
    (tasks,) = counts
    if prompts_per_image == 1:
        assert tasks == 2 * 4  # two steps of batch 4
    else:
        assert tasks > 2 * 4  # batch 4 counts images, each with up to 3 tasks
    a = safetensors.torch.load_file(str(results / "rank0.safetensors"))
    b = safetensors.torch.load_file(str(results / "rank1.safetensors"))
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    ckpt = tmp_path / "run" / "checkpoints" / "step-0000002"
    assert (ckpt / "rng-rank0.pt").is_file() and (ckpt / "rng-rank1.pt").is_file()
    init = safetensors.torch.load_file(str(tmp_path / "run" / "checkpoints" / "step-0000001" / "model.safetensors"))
    assert any(not torch.equal(init[k], a[k]) for k in a if k in init)  # the second step updated the weights
