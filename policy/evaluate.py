"""Offline evaluation of a checkpoint on held-out episodes (open loop, per window).

``python -m uniwam_policy.evaluate --ckpt DIR --data synthetic:8:8:48 --seed 1000``

For every evaluated window it samples an action chunk with the cached 10-step Euler sampler
(both streams packed) and reports errors in raw units next to two constant baselines computed
on the same windows: ``zero`` (no motion: zero nav increments / velocities, current
end-effector pose held) and ``mean`` (the per-position mean of the ground truth over the
evaluated windows, an oracle constant predictor).

Every architecture variant and ablation (``uniwam_policy.variants``) is evaluated through the
checkpoint's ``model.layout``: the sampler's noise has the row width of the layout, each row's
own stream vector is read back with ``from_row``, and the column groups follow the stream's
vector ``[act | aux parts]``:

- nav, ``nav_action="pose"``: ``xy_m``, ``theta_rad`` and ``final_waypoint_xy_m`` (the last
  increment's position); ``nav_action="velocity"``: ``v_mps``, ``omega_radps`` and
  ``final_waypoint_xy_m`` of the chunk integrated as a unicycle at ``CONTROL_HZ`` (windows whose
  ticks are all valid);
- nav aux: ``bbox`` / ``map_uv`` where the layout has them (the ``no_bbox`` / ``no_map``
  ablations drop the group);
- manip: ``xyz_m`` (left arm), ``gripper`` (left), ``tracks_uv`` (left arm's track); the
  ``hold`` baseline is the current left-arm position (``state[:3]``), mapped into the robot
  base frame with the episode's ``T_base_cam`` for ``manip_frame="base"`` (``eef_base``).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
import torch

from .checkpoint import load_checkpoint
from .data import CONTROL_HZ, Window, collate, make_window
from .inference import ActionSampler
from .model import ActionLayout, pack_order
from .tokenizer import frames_to_float
from .train import load_sources

__all__ = ["evaluate", "eval_windows", "column_groups", "integrate_unicycle", "main"]


def eval_windows(sources, cfg, stride: int = 6) -> list[tuple[Window, dict, int]]:
    """(window, episode, start) of every evaluated window, in evaluation order: each source,
    each episode, starts 0, stride, ... (before the last frame)."""
    return [(make_window(src[i], t, cfg), src[i], t) for src in sources for i in range(len(src))
            for t in range(0, src[i]["frames"].shape[0] - 1, stride)]


def column_groups(lay: ActionLayout, s: str, nav_action: str = "pose") -> dict[str, list[int]]:
    """Reported column groups of stream ``s``'s vector ``[act | aux]`` in layout ``lay``."""
    k = lay.act[s]
    if s == "nav":
        out = ({"v_mps": [0], "omega_radps": [1]} if nav_action == "velocity"
               else {"xy_m": [0, 1], "theta_rad": [2]})
        o = k
        for name, w in lay.aux_parts[s]:
            out[name] = list(range(o, o + w))
            o += w
        return out
    return {"xyz_m": [0, 1, 2], "gripper": [9], "tracks_uv": [k, k + 1]}


def integrate_unicycle(vel: np.ndarray, hz: float = CONTROL_HZ) -> np.ndarray:
    """(..., H, 2) (v m/s, omega rad/s) per tick -> (..., H, 2) xy after each tick, in the base
    frame at the chunk start (the inverse of ``data.nav_velocities`` for a unicycle base)."""
    v, w = vel[..., 0] / hz, vel[..., 1] / hz
    th = np.cumsum(w, -1) - w  # heading during each tick
    return np.stack([np.cumsum(v * np.cos(th), -1), np.cumsum(v * np.sin(th), -1)], -1)


@torch.no_grad()
def evaluate(ckpt: str, data: list[str], seed: int = 1000, stride: int = 6, batch: int = 16,
             device: str = "cpu") -> dict:
    torch.set_flush_denormal(True)
    model, tok, cfg, stats, state = load_checkpoint(ckpt, device)
    model.eval()
    tok.eval()
    lay = model.layout
    m = cfg.model
    sources = load_sources(data, cfg, seed)
    sampler = ActionSampler(model, tok, cfg.train.inference_steps)
    items = eval_windows(sources, cfg, stride)
    wins = [w for w, _, _ in items]
    gen = torch.Generator().manual_seed(seed)
    pred = {"nav": [], "manip": []}
    true = {"nav": [], "manip": []}
    valid = {"nav": [], "manip": []}
    cur = {"manip": []}
    for k in range(0, len(items), batch):
        chunk = items[k: k + batch]
        b = collate([w for w, _, _ in chunk], cfg, stats)
        counts = b["counts"]
        frame = frames_to_float(b["frames"][:, 0], cfg.tokenizer.canvas_hw).to(device)
        ids, tm = model.text.tokenize(b["instruction"])
        noise = {s: torch.randn(n, m.horizon, lay.row_dim(s), generator=gen).to(device)
                 for s, n in counts.items() if n}
        x = sampler(counts, frame, ids.to(device), tm.to(device), b["state"].to(device),
                    b["state_valid"].to(device), noise)
        by = {s: [(w, ep, t) for w, ep, t in chunk if w.stream == s] for s in pack_order()}
        for s in x:
            y = lay.from_row(s, x[s].float().cpu().numpy())  # (B_s, H, dim_s) normalised
            pred[s].append(stats.denorm(s, y))
            true[s].append(np.stack([w.target for w, _, _ in by[s]]))
            valid[s].append(np.stack([w.valid for w, _, _ in by[s]]))
            if s == "manip":
                c = np.stack([w.state[:3] for w, _, _ in by[s]]).astype(np.float64)
                if m.manip_frame == "base":  # the targets' frame: robot base at the start tick
                    T = np.stack([np.asarray(ep["T_base_cam"], np.float64)[t]
                                  for _, ep, t in by[s]])
                    c = np.einsum("bij,bj->bi", T[:, :3, :3], c) + T[:, :3, 3]
                cur["manip"].append(c.astype(np.float32))
    out: dict = {"checkpoint": ckpt, "train_step": state.get("step"), "windows": len(wins),
                 "data": data, "seed": seed, "config": cfg.name,
                 "variants": state.get("variants", []), "arch": m.arch,
                 "nav_action": m.nav_action, "manip_frame": m.manip_frame}
    for s in ("nav", "manip"):
        if not pred[s]:
            continue
        p, t, v = (np.concatenate(a) for a in (pred[s], true[s], valid[s]))
        mean = np.where(v, t, 0).sum(0) / np.maximum(v.sum(0), 1)  # (H, dim)

        def err(q, cols, p=p, t=t, v=v):
            mk = v[..., cols]
            return float(np.abs(q[..., cols] - t[..., cols])[mk].mean()) if mk.any() else None

        if s == "nav":
            base = {"zero": np.zeros_like(p), "mean": np.broadcast_to(mean, p.shape)}
        else:
            hold = np.zeros_like(p)
            hold[..., 0:3] = np.concatenate(cur["manip"])[:, None]
            base = {"hold": hold, "mean": np.broadcast_to(mean, p.shape)}
        res = {}
        for g, cols in column_groups(lay, s, m.nav_action).items():
            res[g] = {"model": err(p, cols), **{k: err(q, cols) for k, q in base.items()}}
        if s == "nav":
            res["final_waypoint_xy_m"] = _final_waypoint(p, t, v, mean, m.nav_action)
        out[s] = res
    return out


def _final_waypoint(p, t, v, mean, nav_action: str) -> dict:
    """Position error of the chunk's last waypoint: model, zero (no motion), mean."""
    if nav_action == "velocity":  # integrate the commands; needs every tick of the window
        fin = v[..., 0].all(1)
        p, t = integrate_unicycle(p[..., :2]), integrate_unicycle(t[..., :2])
        mean = integrate_unicycle(mean[..., :2])
    else:
        fin = v[:, -1, 0]
    if not fin.any():
        return {"model": None, "zero": None, "mean": None}
    pe, te = p[:, -1, :2], t[:, -1, :2]
    return {"model": float(np.hypot(*(pe - te).T)[fin].mean()),
            "zero": float(np.hypot(*te.T)[fin].mean()),
            "mean": float(np.hypot(*(mean[-1, :2] - te).T)[fin].mean())}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m uniwam_policy.evaluate")
    p.add_argument("--ckpt", required=True)
    p.add_argument("--data", action="append", required=True)
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--stride", type=int, default=6)
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    res = evaluate(a.ckpt, a.data, a.seed, a.stride, device=a.device)
    txt = json.dumps(res, indent=1)
    print(txt)
    if a.out:
        with open(a.out, "w") as f:
            f.write(txt)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
