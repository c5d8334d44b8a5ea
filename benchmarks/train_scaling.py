"""Multi-GPU training throughput of UniWAM under torchrun (issue 8).

GPU host with N cards:
    python benchmarks/train_scaling.py --device cuda --nproc N
        1. small preset, DDP, 1 process           -> samples/s
        2. small preset, DDP, N processes         -> samples/s and scaling efficiency
           (weak scaling: the per-GPU batch is fixed, global batch = per-GPU batch x N)
        3. paper preset, FSDP (FULL_SHARD per MoT layer), N processes -> samples/s per GPU
           (the report: about 37.5 per H200, 600 samples/s on 16 H200s)
CPU smoke (gloo):
    python benchmarks/train_scaling.py --device cpu --nproc 2
        tiny preset, DDP, 1 and 2 processes, plus a 2-process FSDP tiny run. CPU numbers are a
        smoke test of the code path, not a scaling measurement.

Each run times the policy training step of ``uniwam_policy.distributed`` (the frozen tokenizer's
encode of the batch, forward, backward with the DDP/FSDP gradient reduction, grad clipping,
AdamW) on random frames and targets (``data.fake_batch``; half nav, half manip rows per rank),
bf16 autocast on CUDA, random weights. Results go to
benchmarks/results/train_scaling_<machine>.json (or --out), labelled with the machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import subprocess
import sys
import time

import torch

try:
    import uniwam_policy  # noqa: F401
except ImportError:  # running from a checkout without the editable install
    import importlib.util

    _here = os.path.dirname(os.path.abspath(__file__))
    _spec = importlib.util.spec_from_file_location(
        "uniwam_policy", os.path.join(_here, "..", "policy", "__init__.py"),
        submodule_search_locations=[os.path.join(_here, "..", "policy")])
    _mod = importlib.util.module_from_spec(_spec)
    sys.modules["uniwam_policy"] = _mod
    _spec.loader.exec_module(_mod)

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")


# --------------------------------------------------------------------------------------------
# worker (one rank, launched by torchrun)
# --------------------------------------------------------------------------------------------
def worker(a) -> None:
    import torch.distributed as dist
    from uniwam_policy.config import get_preset
    from uniwam_policy.data import fake_batch
    from uniwam_policy.distributed import (
        _slice_noise,
        draw_global_noise,
        init_distributed,
        sharded_training_losses,
        wrap_model,
    )
    from uniwam_policy.model import UniWAM
    from uniwam_policy.tokenizer import build_tokenizer

    torch.set_num_threads(a.threads)
    env = init_distributed(a.device)
    dev = env.device
    cfg = get_preset(a.preset)
    torch.manual_seed(0)
    t_build = time.time()
    meta = a.strategy == "fsdp"
    if meta:  # paper preset: no full fp32 copy per rank on the host; random init after sharding
        with torch.device("meta"):
            core = UniWAM(cfg)
    else:
        core = UniWAM(cfg)
    step_mod = wrap_model(core, env, a.strategy)
    if meta:
        step_mod.to_empty(device=dev)
        with torch.no_grad():
            for n, p in core.named_parameters():
                if n.endswith(("norm.weight", "norm_x.weight")):
                    p.fill_(1.0)
                else:
                    p.normal_(0.0, 0.02)
    build_s = time.time() - t_build
    tok = build_tokenizer(cfg.tokenizer).to(dev).eval().requires_grad_(False)
    opt = torch.optim.AdamW(core.parameters(), lr=1e-4, weight_decay=0.01, betas=(0.9, 0.99))
    b = a.per_rank_batch
    b_manip = b // 2
    batch = fake_batch(cfg, b_nav=b - b_manip, b_manip=b_manip, seed=env.rank)
    counts = batch["counts"]
    gen = torch.Generator().manual_seed(env.rank)
    noise = _slice_noise(draw_global_noise(cfg, counts, gen), counts, 0, b)
    amp = dev.type == "cuda"

    def step():
        with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=amp):
            losses = sharded_training_losses(step_mod, core, tok, batch, cfg, noise, dev)
        opt.zero_grad(set_to_none=True)
        losses["loss"].backward()
        torch.nn.utils.clip_grad_norm_(core.parameters(), 1.0)
        opt.step()
        return losses["loss"]

    for _ in range(a.warmup):
        step()
    if dev.type == "cuda":
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
    dist.barrier()
    t0 = time.perf_counter()
    for _ in range(a.iters):
        loss = step()
    float(loss.detach())
    if dev.type == "cuda":
        torch.cuda.synchronize()
    dist.barrier()
    dt = time.perf_counter() - t0
    t = torch.tensor([dt], dtype=torch.float64, device=dev)  # NCCL reduces only CUDA tensors
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    dt = float(t)
    if env.is_main:
        n_params = sum(p.numel() for p in core.parameters())
        res = {
            "preset": a.preset, "strategy": a.strategy, "world_size": env.world,
            "backend": env.backend, "per_rank_batch": b, "global_batch": b * env.world,
            "iters": a.iters, "warmup": a.warmup, "seconds": round(dt, 4),
            "step_ms": round(1000 * dt / a.iters, 2),
            "samples_per_s": round(b * env.world * a.iters / dt, 3),
            "samples_per_s_per_rank": round(b * a.iters / dt, 3),
            "params": n_params, "build_s": round(build_s, 1),
            "amp_bf16": amp, "final_loss": float(loss),
        }
        if dev.type == "cuda":
            res["peak_mem_gib_rank0"] = round(torch.cuda.max_memory_allocated() / 2**30, 2)
        with open(a.result, "w") as f:
            json.dump(res, f)
    dist.destroy_process_group()


# --------------------------------------------------------------------------------------------
# launcher
# --------------------------------------------------------------------------------------------
def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def launch(a, preset: str, strategy: str, nproc: int, batch: int, tag: str) -> dict:
    import tempfile

    fd, res = tempfile.mkstemp(suffix=".json")
    os.close(fd)
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", str(nproc),
           "--master_addr", "127.0.0.1", "--master_port", str(_free_port()),
           os.path.abspath(__file__), "--worker", "--device", a.device, "--preset", preset,
           "--strategy", strategy, "--per-rank-batch", str(batch), "--iters", str(a.iters),
           "--warmup", str(a.warmup), "--threads", str(a.threads), "--result", res]
    env = {**os.environ, "OMP_NUM_THREADS": str(a.threads)}
    t0 = time.time()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if r.returncode != 0:
        out = {"error": (r.stdout[-2000:] + r.stderr[-4000:]), "returncode": r.returncode}
    else:
        out = json.load(open(res))
    os.remove(res)
    out["wall_s"] = round(time.time() - t0, 1)
    print(f"[{tag}] " + json.dumps({k: v for k, v in out.items() if k != "error"}), flush=True)
    if "error" in out:
        print(out["error"], file=sys.stderr, flush=True)
    return out


def machine() -> dict:
    m = {"host_cpu": platform.processor() or platform.machine(), "cpu_count": os.cpu_count(),
         "torch": torch.__version__, "python": platform.python_version()}
    if torch.cuda.is_available():
        m["gpu"] = torch.cuda.get_device_name(0)
        m["gpu_count"] = torch.cuda.device_count()
    try:
        m["load_avg_1m_start"] = os.getloadavg()[0]
    except OSError:
        pass
    return m


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--nproc", type=int, default=None,
                   help="N processes (default: all visible GPUs; 2 on CPU)")
    p.add_argument("--small-batch", type=int, default=None,
                   help="per-GPU batch of the small preset (default 32 on GPU, 2 tiny on CPU)")
    p.add_argument("--paper-batch", type=int, default=4, help="per-GPU batch, paper preset")
    p.add_argument("--skip-paper", action="store_true")
    p.add_argument("--iters", type=int, default=None)
    p.add_argument("--warmup", type=int, default=None)
    p.add_argument("--threads", type=int, default=1, help="torch threads per process (CPU)")
    p.add_argument("--out", default=None)
    # worker-only
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--preset", default="small", help=argparse.SUPPRESS)
    p.add_argument("--strategy", default="ddp", help=argparse.SUPPRESS)
    p.add_argument("--per-rank-batch", type=int, default=2, help=argparse.SUPPRESS)
    p.add_argument("--result", default="", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    gpu = a.device.startswith("cuda")
    if a.iters is None:
        a.iters = 20 if gpu else 5
    if a.warmup is None:
        a.warmup = 5 if gpu else 2
    if a.worker:
        worker(a)
        return 0
    if gpu and not torch.cuda.is_available():
        raise SystemExit("--device cuda but no GPU is visible")
    n = a.nproc or (torch.cuda.device_count() if gpu else 2)
    out: dict = {"machine": machine(), "device": "cuda" if gpu else "cpu", "nproc": n,
                 "iters": a.iters, "warmup": a.warmup,
                 "note": ("GPU measurement" if gpu else
                          "CPU/gloo smoke test of the distributed code path (tiny preset); "
                          "not a GPU number and not a scaling measurement")}
    runs = {}
    if gpu:
        sb = a.small_batch or 32
        runs["small_ddp_1"] = launch(a, "small", "ddp", 1, sb, "small ddp x1")
        if n > 1:
            runs[f"small_ddp_{n}"] = launch(a, "small", "ddp", n, sb, f"small ddp x{n}")
        if not a.skip_paper:
            runs[f"paper_fsdp_{n}"] = launch(a, "paper", "fsdp", n, a.paper_batch,
                                             f"paper fsdp x{n}")
        key = "small"
    else:
        sb = a.small_batch or 2
        runs["tiny_ddp_1"] = launch(a, "tiny", "ddp", 1, sb, "tiny ddp x1")
        if n > 1:
            runs[f"tiny_ddp_{n}"] = launch(a, "tiny", "ddp", n, sb, f"tiny ddp x{n}")
            runs[f"tiny_fsdp_{n}"] = launch(a, "tiny", "fsdp", n, sb, f"tiny fsdp x{n}")
        key = "tiny"
    out["runs"] = runs
    one, many = runs.get(f"{key}_ddp_1", {}), runs.get(f"{key}_ddp_{n}", {})
    if n == 1:
        out["scaling_efficiency"] = None  # one process: nothing to scale against
        out["note"] += "; one GPU only: no scaling efficiency"
    elif "samples_per_s" in one and "samples_per_s" in many:
        out["scaling_efficiency"] = round(many["samples_per_s"] / (n * one["samples_per_s"]), 3)
        out["speedup"] = round(many["samples_per_s"] / one["samples_per_s"], 3)
    pf = runs.get(f"paper_fsdp_{n}", {})
    if "samples_per_s_per_rank" in pf:
        out["paper_fsdp_samples_per_s_per_gpu"] = pf["samples_per_s_per_rank"]
        out["report_reference"] = "about 37.5 samples/s per H200 (600 on 16 H200s)"
    name = out["machine"].get("gpu", "") if gpu else f"cpu_smoke_{os.cpu_count()}core"
    name = f"{n}x_" + "".join(c if c.isalnum() else "_" for c in name).strip("_") if gpu else name
    path = a.out or os.path.join(RESULTS, f"train_scaling_{name}.json")
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        json.dump(out, f, indent=1)
    print(json.dumps({k: v for k, v in out.items() if k != "runs"}, indent=1))
    print(f"wrote {path}")
    return 0 if all("error" not in r for r in runs.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
