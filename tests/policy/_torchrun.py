"""torchrun launches of ``uniwam_policy.train --distributed`` on CPU/gloo, shared by the
distributed tests."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys

ARGS = ["--preset", "tiny", "--data", "synthetic:2:2:40", "--seed", "0", "--tokenizer-steps",
        "3", "--log-every", "1", "--batch-size", "4", "--no-progress"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def torchrun(out: str, steps: int, *extra: str, nproc: int = 2, args=ARGS, timeout: float = 300) -> None:
    """``nproc`` ranks train to ``steps`` into ``out``; fails with the launch's output tail."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", str(nproc),
           "--master_addr", "127.0.0.1", "--master_port", str(free_port()),
           "-m", "uniwam_policy.train", "--distributed", *args, "--steps", str(steps),
           "--out", out, *extra]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]


def train_log(path: str) -> list[dict]:
    return [json.loads(x) for x in open(os.path.join(path, "train_log.jsonl"))]
