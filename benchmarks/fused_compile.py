"""Compile the fused action step's Triton kernels for a Hopper GPU on a machine without one.

    python benchmarks/fused_compile.py                      # the defaults and bn=64,atomic=1
    python benchmarks/fused_compile.py --blocks bn=64,num_stages=5 --arch 90

Device time is scarce; a tile spec that does not compile, does not fit the shared memory, or
whose GEMM loops are not software-pipelined (Triton drops the stages when it cannot prove the
loads aligned) is better found here. It builds a one-layer model of the preset's widths
(``paper``: 1024-wide action expert, 24 x 128 heads, M = 64 token rows) on the CPU, runs
``FusedActionStep`` with every kernel launch recorded instead of run, and compiles each distinct
launch ahead of time for ``--arch`` with the argument specialisation Triton's JIT would apply
(16-byte-aligned pointers, integers divisible by 16). Per kernel it prints and records the
shared memory, the stages asked for and what they imply for the GEMMs' loads in flight, and the
registers and spills ``ptxas -v`` reports. CPU
only: the numbers come from Triton's compiler, not a GPU; the Triton here may differ from the
device's (the JSON records both versions it knows).
"""

from __future__ import annotations

import argparse
import inspect
import os
import re
import subprocess
import sys
import tempfile
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import inference as bench  # noqa: E402  (also makes uniwam_policy importable from a checkout)
from uniwam_policy import fused  # noqa: E402

KERNELS = ("_ln_mod_kernel", "_qkv_kernel", "_attention_kernel", "_matmul_kernel",
           "_matmul_residual_kernel", "_io_kernel")
# the largest dynamic shared memory one block may opt into, bytes (CUDA programming guide)
SMEM_LIMIT = {90: 232448, 100: 232448, 80: 166912, 89: 101376}
_DTYPES = {torch.bfloat16: "bf16", torch.float16: "fp16", torch.float32: "fp32",
           torch.int8: "i8", torch.int32: "i32", torch.int64: "i64", torch.bool: "i1"}


class _Recorder:
    """Stands in for a ``@triton.jit`` kernel: ``kernel[grid](*args, **kw)`` is logged, not run."""

    def __init__(self, jit_fn, log: list):
        self.jit_fn, self.log = jit_fn, log

    def __getitem__(self, grid):
        return lambda *args, **kw: self.log.append((self.jit_fn, tuple(grid), args, kw))


def step_case(preset: str) -> tuple:
    """A one-layer bf16 model of ``preset``'s widths on the CPU with the latency benchmarks'
    inputs, prefilled -> (model, cache, noise, act_sigma), the arguments of one action step."""
    cfg, model, tok, counts, frame, ids, tmask, state, sv, noise = bench.latency_setup(
        preset, torch.device("cpu"), torch.bfloat16, layers=1)
    H = cfg.model.horizon
    with torch.no_grad():
        # the tokenizer in fp32: its bf16 convolutions take about a minute on a CPU
        lat = tok.float().encode_current(frame.float()).to(torch.bfloat16)
        cache = model.prefill(counts, lat, ids, tmask, state, sv,
                              reserve=model.action_tokens(H))
    return model, cache, noise, torch.full((frame.shape[0], H), 0.5)


def record_launches(case: tuple, blocks: fused.Blocks, pdl: bool = True,
                    integrate_steps: int = 0) -> list:
    """[(jit_fn, grid, args, kwargs)] of one ``FusedActionStep`` call on ``case``
    (:func:`step_case`), the kernels logged instead of run; with ``integrate_steps`` > 0,
    of an ``integrate`` of that many Euler steps (the I/O kernel's launches among them)."""
    if fused.triton is None:
        raise SystemExit("benchmarks/fused_compile.py needs the `triton` package")
    model, cache, noise, sig = case
    log: list = []
    originals = {k: getattr(fused, k) for k in KERNELS}
    step = fused.FusedActionStep(model, blocks, pdl=pdl)
    try:
        for k, fn in originals.items():
            setattr(fused, k, _Recorder(fn, log))
        with torch.no_grad():
            if integrate_steps:
                S = integrate_steps
                x = {s: v.float().contiguous() for s, v in noise.items()}
                sigmas = torch.linspace(1.0, 0.0, S + 1)
                step.integrate(cache, x, sigmas[:-1, None, None].expand(S, *sig.shape),
                               sigmas.diff())
            else:
                step(cache, noise, sig)
    finally:
        for k, fn in originals.items():
            setattr(fused, k, fn)
    return log


def _signature(jit_fn, args, kw):
    """-> (signature, constexprs, attrs, options) for ``triton.compile`` of one launch, with
    the JIT's specialisation: pointers and integers marked divisible by 16 where they are."""
    names = list(inspect.signature(jit_fn.fn).parameters)
    bound = dict(zip(names, args, strict=False))
    options = {k: kw[k] for k in ("num_warps", "num_stages") if k in kw}
    bound.update({k: v for k, v in kw.items() if k in names})
    missing = [n for n in names if n not in bound]
    if missing:
        raise ValueError(f"{jit_fn.fn.__name__}: launch lacks {missing}")
    const_idx = {p.num for p in jit_fn.params if p.is_constexpr}
    sig, constexprs, attrs = {}, {}, {}
    for i, n in enumerate(names):
        v = bound[n]
        if i in const_idx:
            sig[n], constexprs[(i,)] = "constexpr", v
        elif isinstance(v, torch.Tensor):
            sig[n] = "*" + _DTYPES[v.dtype]
            if v.data_ptr() % 16 == 0:
                attrs[(i,)] = [["tt.divisibility", 16]]
        elif isinstance(v, int):  # bools too
            sig[n] = "i32" if -2**31 <= int(v) < 2**31 else "i64"
            if int(v) % 16 == 0:
                attrs[(i,)] = [["tt.divisibility", 16]]
        elif isinstance(v, float):
            sig[n] = "fp32"
        else:
            raise TypeError(f"{jit_fn.fn.__name__}.{n}: cannot type {type(v).__name__}")
    return sig, constexprs, attrs, options


def _gemm_stage_bytes(name: str, c: dict) -> int:
    """Bytes of one pipeline stage (a BM x BK activation tile + a BK x BN weight tile, bf16) of
    a GEMM kernel; 0 for the others."""
    if name not in ("_qkv_kernel", "_matmul_kernel", "_matmul_residual_kernel"):
        return 0
    return 2 * c["BK"] * (c["BM"] + c["BN"])


def _ptxas_usage(ptx: str, arch: int) -> dict:
    """Registers a thread and spill bytes (stores) of a kernel's PTX, from ``ptxas -v`` (the
    one Triton ships) -> {"regs": int, "spill_bytes": int}, or {} where ptxas cannot say."""
    from triton.backends.nvidia.compiler import get_ptxas

    with tempfile.TemporaryDirectory() as tmp:
        src = os.path.join(tmp, "k.ptx")
        with open(src, "w") as f:
            f.write(ptx)
        suffix = "a" if arch >= 90 else ""
        r = subprocess.run([get_ptxas(arch).path, "-v", f"--gpu-name=sm_{arch}{suffix}", src,
                            "-o", os.path.join(tmp, "k.cubin")], capture_output=True, text=True)
    regs = re.search(r"Used (\d+) registers", r.stderr)
    spill = re.search(r"(\d+) bytes spill stores", r.stderr)
    if r.returncode or not regs:
        return {}
    return {"regs": int(regs.group(1)), "spill_bytes": int(spill.group(1)) if spill else 0}


def compile_launches(log: list, arch: int = 90) -> list[dict]:
    """Compile each distinct launch of ``log`` for sm_``arch`` -> one row per kernel
    variant: name, constexprs, warps / stages, shared bytes, the stage bytes of a GEMM, the
    launches it stands for, or ``error``."""
    import triton
    from triton.backends.compiler import GPUTarget
    from triton.compiler import ASTSource

    target = GPUTarget("cuda", arch, 128 if arch >= 90 else 64)
    rows: dict = {}
    for jit_fn, grid, args, kw in log:
        sig, consts, attrs, opts = _signature(jit_fn, args, kw)
        key = (jit_fn.fn.__name__, tuple(sig.items()), tuple(sorted(map(str, consts.items()))),
               tuple(sorted(map(str, attrs))), tuple(sorted(opts.items())))
        if key in rows:
            rows[key]["launches"] += 1
            continue
        names = list(sig)
        cnames = {names[i[0]]: v for i, v in consts.items()}
        row = {"kernel": jit_fn.fn.__name__, "grid": list(grid), "constexprs": cnames, **opts,
               "launches": 1}
        try:
            k = triton.compile(ASTSource(fn=jit_fn, signature=sig, constexprs=consts,
                                         attrs=attrs), target=target, options=opts)
            row["shared_bytes"] = int(k.metadata.shared)
            row["stage_bytes"] = _gemm_stage_bytes(row["kernel"], cnames)
            row.update(_ptxas_usage(k.asm["ptx"], arch))
        except Exception as e:  # report, don't hide: this is what the tool is for
            row["error"] = f"{type(e).__name__}: {str(e)[:400]}"
        rows[key] = row
    return list(rows.values())


def check(rows: list[dict], arch: int = 90) -> list[str]:
    """Problems in ``compile_launches`` rows: compile errors, shared memory past the limit of
    one block on sm_``arch``, GEMMs holding fewer than num_stages - 1 stages of tiles (so
    their loads are not pipelined)."""
    limit = SMEM_LIMIT.get(arch, 232448)
    bad = []
    for r in rows:
        what = f"{r['kernel']} {r['constexprs']}"
        if "error" in r:
            bad.append(f"{what}: {r['error']}")
        elif r["shared_bytes"] > limit:
            bad.append(f"{what}: {r['shared_bytes']} B of shared memory > {limit} B on sm_{arch}")
        elif r["stage_bytes"] and r["shared_bytes"] < (r.get("num_stages", 1) - 1) * r["stage_bytes"]:
            bad.append(f"{what}: {r['shared_bytes']} B of shared memory holds fewer than "
                       f"num_stages - 1 = {r['num_stages'] - 1} stages of {r['stage_bytes']} B "
                       "(loads not pipelined)")
    return bad


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--preset", default="paper")
    p.add_argument("--blocks", action="append", default=None, metavar="SPEC",
                   help='fused.Blocks fields, e.g. "bn=64,atomic=1" (repeatable; "" = defaults; '
                        'default: "" and "bn=64,atomic=1")')
    p.add_argument("--arch", type=int, default=90, help="compute capability x 10 (90: H100/H200)")
    p.add_argument("--integrate", type=int, default=2, metavar="STEPS",
                   help="record an integrate of STEPS Euler steps, its I/O kernels among the "
                        "launches (0: one step call, no I/O kernel)")
    p.add_argument("--out", default=None, help="JSON path (default: print only)")
    a = p.parse_args(argv)
    import triton

    specs = a.blocks if a.blocks is not None else ["", "bn=64,atomic=1"]
    out = {"what": "fused step kernels compiled ahead of time on the CPU", "preset": a.preset,
           "arch": a.arch, "triton": triton.__version__, "torch": torch.__version__,
           "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "specs": []}
    blocks = [fused.Blocks.from_spec(spec) for spec in specs]  # bad specs fail before the setup
    case = step_case(a.preset)
    failed = False
    for spec, bl in zip(specs, blocks, strict=True):
        rows = compile_launches(record_launches(case, bl, integrate_steps=a.integrate), a.arch)
        problems = check(rows, a.arch)
        failed |= bool(problems)
        out["specs"].append({"blocks": spec, "kernels": rows, "problems": problems})
        print(f"--blocks {spec!r}")
        for r in rows:
            info = r.get("error") or (f"{r.get('regs', '?')} regs, {r.get('spill_bytes', '?')} B "
                                      f"spilled, shared {r['shared_bytes'] / 1024:.0f} KiB"
                                      + (f", {r['shared_bytes'] // r['stage_bytes']} GEMM stages "
                                         f"of {r['stage_bytes'] // 1024} KiB"
                                         if r["stage_bytes"] else ""))
            print(f"  {r['kernel']:<24} warps {r.get('num_warps')} "
                  f"stages {r.get('num_stages')}: {info}")
        for msg in problems:
            print(f"  PROBLEM {msg}")
    if a.out:
        bench.write_json(a.out, out)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
