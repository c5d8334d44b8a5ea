"""Training entry point: ``uniwam-sim train --preset P --data DIR [--data DIR ...] --steps N
--seed S --out DIR [--batch-size B] [--device D]``.

Stages: (1) the conv video tokenizer is trained by reconstruction for ``tokenizer_steps`` and
frozen (skipped when the output dir already holds a trained one); (2) the UniWAM policy is
trained with flow matching (AdamW, linear warmup + cosine decay, bf16 autocast on CUDA,
optional ``torch.compile`` of the packed layer). The output dir holds the checkpoint (see
``uniwam_policy.checkpoint``), ``train_log.jsonl``, ``tokenizer_log.jsonl`` and
``loss_curve.png``; rerunning with the same ``--out`` resumes (step counter, weights, optimizer
moments, RNG streams keyed by step).

``--data synthetic[:N_NAV:N_MANIP:T]`` uses ``uniwam_policy.data.synthetic_episodes``.

``--distributed`` (or any run under torchrun with WORLD_SIZE > 1) trains on several processes:
``torchrun --nproc_per_node N -m uniwam_policy.train --distributed ...``; DDP for tiny/small,
FSDP for paper (``--strategy``); see ``uniwam_policy.distributed``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np
import torch

from .checkpoint import (
    has_checkpoint,
    load_checkpoint,
    recover_checkpoint,
    save_checkpoint,
    write_text_atomic,
)
from .config import PRESETS, UniWAMConfig, get_preset
from .data import InMemorySource, collate, compute_norm_stats, from_directory, synthetic_episodes
from .model import UniWAM
from .objective import training_losses
from .sampler import StreamSampler
from .tokenizer import build_tokenizer, frames_to_float

__all__ = ["main", "build_parser", "load_sources", "lr_at", "plot_losses"]

LOG_KEYS = ("loss", "video", "nav_act", "nav_aux", "manip_act", "manip_aux")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="uniwam-sim train", description=__doc__.split("\n")[0])
    p.add_argument("--preset", default="tiny", choices=sorted(PRESETS))
    p.add_argument("--data", action="append", required=True,
                   help="episode dir of *.npz, optionally DIR:WEIGHT (the source weight alpha_d of "
                        "the sampling equation, default 1; repeatable), or synthetic[:NAV:MANIP:T]")
    p.add_argument("--steps", type=int, required=True, help="total policy steps (absolute)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True)
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--device", default="cpu")
    p.add_argument("--tokenizer-steps", type=int, default=None)
    p.add_argument("--lr", type=float, default=None)
    p.add_argument("--log-every", type=int, default=None)
    p.add_argument("--ckpt-every", type=int, default=None)
    p.add_argument("--tokenizer-from", default=None, metavar="CKPT_DIR",
                   help="take the frozen video tokenizer from this checkpoint (same tokenizer "
                        "config) and skip tokenizer training, so several runs share one")
    p.add_argument("--compile", action="store_true", help="torch.compile each packed MoT layer")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--variant", action="append", default=[], metavar="NAME",
                   help="architecture variant or ablation applied to the preset (repeatable; "
                        "see uniwam_policy.variants.NAMES); ignored when resuming")
    p.add_argument("--max-minutes", type=float, default=None,
                   help="wall-clock budget for the policy stage: stop at the first step past it, "
                        "save the checkpoint and exit 0 (rerun with the same --out to go on)")
    p.add_argument("--distributed", action="store_true",
                   help="multi-process training under torchrun (nccl on CUDA, gloo on CPU); "
                        "implied when WORLD_SIZE > 1. --batch-size is the global batch")
    p.add_argument("--strategy", choices=("ddp", "fsdp"), default=None,
                   help="with --distributed: DDP or FSDP (default: fsdp for paper, else ddp)")
    return p


def load_sources(specs: list[str], cfg: UniWAMConfig, seed: int) -> list:
    out = []
    for spec in specs:
        if spec.startswith("synthetic"):
            parts = spec.split(":")[1:]
            try:
                n_nav, n_manip, T = ([int(x) for x in parts] + [8, 8, 48][len(parts):])[:3]
            except ValueError as e:
                raise ValueError(f"bad --data spec {spec!r}: use synthetic:NAV:MANIP:T") from e
            eps = synthetic_episodes(n_nav, n_manip, T, seed=seed, hw=cfg.tokenizer.canvas_hw)
            out.append(InMemorySource(eps, name="synthetic"))
        else:
            path, weight = _split_weight(spec)
            out.append(from_directory(path, weight=weight))
    return out


def _split_weight(spec: str) -> tuple[str, float]:
    """``DIR[:WEIGHT]`` -> (DIR, WEIGHT); a directory whose name holds ':' still works as is."""
    head, sep, tail = spec.rpartition(":")
    if not sep or os.path.isdir(spec):
        return spec, 1.0
    try:
        weight = float(tail)
    except ValueError:
        return spec, 1.0
    if not weight > 0 or not math.isfinite(weight):
        raise ValueError(f"bad --data weight in {spec!r}: must be a finite number > 0")
    return head, weight


def lr_at(step: int, total: int, base: float, warmup: int) -> float:
    """Linear warmup then cosine decay to 10% of ``base``; ``step`` counts from 0."""
    if step < warmup:
        return base * (step + 1) / warmup
    frac = (step - warmup) / max(1, total - warmup)
    return base * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * min(1.0, frac))))


def resume_log(log_path: str, step: int) -> float:
    """Make ``train_log.jsonl`` hold the history of a run resumed at checkpoint ``step``: rows
    logged after that checkpoint by the interrupted process (their steps are trained again) are
    dropped, so every step appears once. Returns the elapsed ``time_s`` of the last row kept (s;
    0.0 without one), from which the resumed run counts on. Rewritten atomically."""
    if not os.path.isfile(log_path):
        return 0.0
    with open(log_path) as f:
        lines = [x for x in f if x.strip()]
    keep: list[tuple[str, dict]] = []  # (line, its row)
    for x in lines:
        try:
            row = json.loads(x)
        except json.JSONDecodeError:  # a row cut off by the interruption
            continue
        if row["step"] <= step:
            keep.append((x if x.endswith("\n") else x + "\n", row))
    if len(keep) != len(lines):
        write_text_atomic(log_path, "".join(x for x, _ in keep))
    return float(keep[-1][1].get("time_s", 0.0)) if keep else 0.0


def plot_losses(log_path: str, png_path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(x) for x in open(log_path) if x.strip()]
    if not rows:
        return
    fig, ax = plt.subplots(figsize=(7, 4))
    steps = [r["step"] for r in rows]
    for k in LOG_KEYS:
        ax.plot(steps, [r[k] for r in rows], label=k, lw=2 if k == "loss" else 1)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("flow-matching loss")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(png_path, dpi=100)
    plt.close(fig)


def _window_frames(sampler: StreamSampler, rng, n: int, cfg) -> torch.Tensor:
    ws = sampler.sample(rng, n)
    fr = torch.from_numpy(np.stack([w.frames for w in ws]))  # (n, F, H, W, 3)
    return frames_to_float(fr, cfg.tokenizer.canvas_hw)  # (n, F, 3, H, W)


def train_tokenizer(tokenizer, sampler, cfg, seed, device, out, progress=True) -> None:
    tc = cfg.train
    opt = torch.optim.Adam(tokenizer.parameters(), lr=tc.tokenizer_lr)
    log = open(os.path.join(out, "tokenizer_log.jsonl"), "a")
    it = range(tc.tokenizer_steps)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="tokenizer", dynamic_ncols=True)
    tokenizer.train()
    for step in it:
        rng = np.random.default_rng([seed, 7, step])
        x = _window_frames(sampler, rng, min(4, cfg.train.batch_size), cfg).to(device)
        loss = tokenizer.reconstruction_loss(x)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if step % 10 == 0 or step == tc.tokenizer_steps - 1:
            log.write(json.dumps({"step": step + 1, "recon": loss.item()}) + "\n")
            if progress:
                it.set_postfix(recon=f"{loss.item():.4f}")
    log.close()
    tokenizer.eval()
    n = _stat_windows(sampler, seed)
    tokenizer.fit_latent_stats(_window_frames(sampler, np.random.default_rng([seed, 8]), n,
                                              cfg).to(device))


def _stat_windows(sampler: StreamSampler, seed: int, want: int = 16) -> int:
    """How many windows the latent statistics use: ``want``, or as many as the draw of
    ``default_rng([seed, 8])`` finds ``min_start_sep`` apart when the data has fewer."""
    n = min(want, sampler.n_windows())
    while n > 1:
        try:
            sampler.draw(np.random.default_rng([seed, 8]), n)
            break
        except ValueError:  # too few windows min_start_sep apart
            n -= 1
    if n < want:
        print(f"note: tokenizer latent statistics from {n} windows (the data has no more that "
              f"are min_start_sep={sampler.cfg.train.min_start_sep} frames apart; {want} wanted)",
              file=sys.stderr)
    return n


def adopt_tokenizer(path: str, cfg: UniWAMConfig, state: dict, device="cpu"):
    """``--tokenizer-from``: the frozen tokenizer of the checkpoint at ``path`` (whose tokenizer
    config must equal ``cfg``'s), marked in the run's ``state`` as trained, so no tokenizer phase
    runs, now or on a resume."""
    from .checkpoint import load_tokenizer

    tokenizer = load_tokenizer(path, cfg.tokenizer, device)
    state["tokenizer_trained"] = True
    state["tokenizer_from"] = os.path.abspath(path)
    return tokenizer


def check_resume_seed(state: dict, seed: int, out: str) -> None:
    """A resumed run must draw the batches and noise of an uninterrupted one: refuse another
    ``--seed`` than the checkpoint's."""
    if state.get("seed") is not None and int(state["seed"]) != seed:
        raise ValueError(f"{out} was trained with --seed {state['seed']}, not --seed {seed}: "
                         f"resume it with --seed {state['seed']} (or use another --out)")


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.steps < 0:
        raise ValueError(f"--steps must be >= 0, got {args.steps}")
    if args.max_minutes is not None and args.max_minutes <= 0:
        raise ValueError(f"--max-minutes must be > 0, got {args.max_minutes}")
    if args.distributed or int(os.environ.get("WORLD_SIZE", "1")) > 1:
        from .distributed import train_distributed

        return train_distributed(args)
    device = torch.device(args.device)
    torch.set_flush_denormal(True)  # CPU: denormal activations made conv backward ~5x slower
    os.makedirs(args.out, exist_ok=True)
    torch.manual_seed(args.seed)
    recover_checkpoint(args.out)  # a save killed midway: finish it or drop it
    resumed = has_checkpoint(args.out)
    if resumed:
        model, tokenizer, cfg, stats, state = load_checkpoint(args.out, device)
        check_resume_seed(state, args.seed, args.out)
        if state.get("preset") not in (None, args.preset):
            print(f"note: resuming a {state['preset']!r} checkpoint from {args.out} "
                  f"(ignoring --preset {args.preset})", file=sys.stderr)
        if int(state.get("step", 0)) >= args.steps:
            # leave a finished run untouched: rewriting identical weights would change the
            # checkpoint's file times, which key evaluation resume (uniwam_sim.evaluate)
            print(f"{args.out}: already trained to step {state['step']} (--steps {args.steps}); "
                  "nothing to do", file=sys.stderr)
            return 0
    else:
        from .variants import apply as apply_variants

        cfg = apply_variants(get_preset(args.preset), *args.variant)
        state = {"step": 0, "seed": args.seed, "preset": args.preset, "tokenizer_trained": False,
                 "variants": list(args.variant)}
    over = {k: v for k, v in {
        "batch_size": args.batch_size, "tokenizer_steps": args.tokenizer_steps, "lr": args.lr,
        "log_every": args.log_every, "ckpt_every": args.ckpt_every}.items() if v is not None}
    if over:
        cfg = cfg.replace(train=over)
    sources = load_sources(args.data, cfg, args.seed)
    sampler = StreamSampler(sources, cfg)
    progress = not args.no_progress
    if not resumed:
        model = UniWAM(cfg).to(device)
        tokenizer = build_tokenizer(cfg.tokenizer).to(device)
        stats = compute_norm_stats(sources, cfg, seed=args.seed)
        if args.tokenizer_from:
            tokenizer = adopt_tokenizer(args.tokenizer_from, cfg, state, device)
            save_checkpoint(args.out, model, tokenizer, cfg, stats, state)
    if not state.get("tokenizer_trained"):
        train_tokenizer(tokenizer, sampler, cfg, args.seed, device, args.out, progress)
        state["tokenizer_trained"] = True
        save_checkpoint(args.out, model, tokenizer, cfg, stats, state)
    tokenizer.requires_grad_(False).eval()

    tc = cfg.train
    opt = torch.optim.AdamW(model.parameters(), lr=tc.lr, weight_decay=tc.weight_decay,
                            betas=(0.9, 0.99))
    if resumed:
        from .checkpoint import load_optimizer

        load_optimizer(args.out, opt, device)
    if args.compile:
        for layer in model.layers:
            layer.compile(fullgraph=True)
    log_path = os.path.join(args.out, "train_log.jsonl")
    start = int(state["step"])
    total = args.steps
    amp = device.type == "cuda"
    it = range(start, total)
    if progress and start < total:
        from tqdm import tqdm

        it = tqdm(it, initial=start, total=total, desc="train", dynamic_ncols=True)
    model.train()
    t0 = time.time()
    deadline = None if args.max_minutes is None else t0 + 60.0 * args.max_minutes
    t_log = t0 - resume_log(log_path, start)  # time_s counts on over a resume
    acc: dict[str, list[float]] = {k: [] for k in LOG_KEYS}

    def make_batch(step: int) -> dict:
        # The batch of a step depends on (seed, step) alone, so building it one step ahead on a
        # worker thread (overlapping the accelerator) changes nothing in what is trained on.
        return collate(sampler.sample(np.random.default_rng([args.seed, step]), tc.batch_size),
                       cfg, stats)

    from concurrent.futures import ThreadPoolExecutor

    pool = ThreadPoolExecutor(max_workers=1)
    nxt = pool.submit(make_batch, start) if start < total else None
    with open(log_path, "a") as log:
        for step in it:
            gen = torch.Generator().manual_seed(args.seed * 1_000_003 + step)
            batch = nxt.result()
            nxt = pool.submit(make_batch, step + 1) if step + 1 < total else None
            lr = lr_at(step, total, tc.lr, tc.warmup_steps)
            for g in opt.param_groups:
                g["lr"] = lr
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp):
                losses = training_losses(model, tokenizer, batch, cfg, gen, device)
            opt.zero_grad(set_to_none=True)
            losses["loss"].backward()
            gnorm = torch.nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip)
            opt.step()
            for k in LOG_KEYS:
                acc[k].append(float(losses[k].detach()))
            done = step + 1
            out_of_time = deadline is not None and time.time() > deadline
            if done % tc.log_every == 0 or done == total or (out_of_time and acc["loss"]):
                row = {"step": done, **{k: float(np.mean(v)) for k, v in acc.items()},
                       "lr": lr, "grad_norm": float(gnorm), "n_nav": batch["counts"]["nav"],
                       "n_manip": batch["counts"]["manip"], "time_s": round(time.time() - t_log, 2)}
                log.write(json.dumps(row) + "\n")
                log.flush()
                acc = {k: [] for k in LOG_KEYS}
                if progress:
                    it.set_postfix(loss=f"{row['loss']:.3f}")
            if done % tc.ckpt_every == 0 or done == total or out_of_time:
                state["step"] = done
                save_checkpoint(args.out, model, tokenizer, cfg, stats, state, opt)
            if out_of_time and done < total:
                print(f"--max-minutes {args.max_minutes} reached at step {done}/{total}; "
                      f"checkpoint saved in {args.out}", file=sys.stderr)
                break
    pool.shutdown(wait=True, cancel_futures=True)
    if os.path.isfile(log_path):
        plot_losses(log_path, os.path.join(args.out, "loss_curve.png"))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main(sys.argv[1:]))
