"""The closed-loop policy object (same interface as the scripted experts).

``infer(obs)`` takes the env observation ``{"images": {role: uint8 (H, W, 3)}, "state": (S,),
"instruction": str}`` and returns ``{"nav": float32 (H, 3), "manip": float32 (H, 20)}`` for the
active streams plus ``"aux"`` predictions (``nav_bbox`` (H, 4), ``nav_map_uv`` (H, 2),
``manip_tracks`` (H, 4), ``manip_vis`` (H, 2) in [0, 1]). Rotations come back as rot6d of a
Gram-Schmidt-orthonormalised matrix and grippers are clipped to [0, 1].

Variants (``uniwam_policy.variants``) change what comes back:

- ``velocity_actions``: ``metadata["interface"] == "velocity"`` and ``"nav"`` is (H, 2) body
  velocity commands (v m/s, omega rad/s), one per 15 Hz tick;
- ``no_bbox`` / ``no_map``: the removed target is absent from ``"aux"``;
- ``eef_base``: the model predicts base-frame EEF poses; ``infer`` maps them into the current
  main-camera frame the env expects with ``obs["T_base_cam"]`` (4, 4), the main camera pose in
  the robot base frame (``uniwam_sim`` envs with an arm put it in every observation); without
  that key it raises ``ValueError``. A manip prefix is given in the camera frame as usual;
- the architecture variants return the same format.

Asynchronous execution: pass ``obs["prefix"] = {"nav": (P, 3) or (P, 9), "manip": (P, 20) or
(P, 26)}`` (actions already committed for execution, expressed in the new chunk's frame; widths
follow the variant: velocity (P, 2), no_bbox nav (P, 3) or (P, 5), ...); they are re-imposed at
every denoising step. Missing auxiliary dims of a prefix are taken from the previous chunk's
prediction at the same positions (or left at the normalised mid-point).
"""

from __future__ import annotations

import os
import warnings

import numpy as np
import torch

from .checkpoint import load_checkpoint
from .config import STREAMS, other_stream
from .data import NormStats, _pad_state, eef_change_frame, obs_canvas
from .inference import MODES, ActionSampler
from .model import UniWAM, pack_order
from .tokenizer import frames_to_float

__all__ = ["UniWAMPolicy", "load_policy", "rot6d_orthonormalize"]


def rot6d_orthonormalize(r6: np.ndarray) -> np.ndarray:
    """(..., 6) [R[:,0], R[:,1]] -> the same columns after Gram-Schmidt."""
    a, b = r6[..., :3], r6[..., 3:]
    a = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-8)
    b = b - (a * b).sum(-1, keepdims=True) * a
    b = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-8)
    return np.concatenate([a, b], -1)


class UniWAMPolicy:
    def __init__(self, model: UniWAM, tokenizer, stats: NormStats, device="cpu",
                 streams=None, seed: int = 0, mode: str = "eager", name: str = "uniwam",
                 use_cache: bool = True):
        self.cfg = model.cfg
        streams = list(streams) if streams is not None else list(STREAMS)
        bad = [s for s in streams if s not in STREAMS]
        if bad or not streams:
            raise ValueError(f"streams must be a non-empty subset of {STREAMS}, got {streams}")
        self.streams = [s for s in ("nav", "manip") if s in streams]
        self.device = torch.device(device)
        if self.device.type == "cpu":
            torch.set_flush_denormal(True)  # denormal activations slow CPU kernels (~20 % here)
        self.model = model.to(self.device).eval()
        self.tokenizer = tokenizer.to(self.device).eval()
        self.stats, self.seed = stats, int(seed)
        self.sampler = ActionSampler(self.model, self.tokenizer, self.cfg.train.inference_steps,
                                     mode=mode, use_cache=use_cache)
        self.layout = self.model.layout
        mc = self.cfg.model
        velocity = mc.nav_action == "velocity"
        self.metadata = {
            "name": name, "streams": list(self.streams),
            "interface": "velocity" if velocity else "pose",
            "action_horizon": self.cfg.model.horizon, "control_hz": 15,
            "preset": self.cfg.name, "inference_steps": self.cfg.train.inference_steps,
            "nav_frame": ("body velocity (v m/s, omega rad/s) held during tick k" if velocity else
                          "base frame at chunk start (x fwd, y left), waypoint k after k+1 ticks"),
            "manip_frame": "current main camera frame (OpenCV)",
            "arch": mc.arch,
        }
        if mc.manip_frame == "base":
            self.metadata["manip_frame"] += (" (predicted in the robot base frame, converted "
                                             "with obs['T_base_cam'])")
        self.reset()

    def reset(self) -> None:
        self._gen = torch.Generator().manual_seed(self.seed)
        self._last: dict[str, np.ndarray] = {}
        self._warned_prefix: set[int] = set()  # prefix lengths already warned about

    def _T_base_cam(self, obs: dict) -> np.ndarray | None:
        """obs["T_base_cam"] (4, 4) when the manip stream predicts base-frame targets."""
        if self.cfg.model.manip_frame != "base" or "manip" not in self.streams:
            return None
        T = obs.get("T_base_cam")
        if T is None:
            raise ValueError("this checkpoint (manip_frame='base', variant eef_base) predicts "
                             "base-frame EEF targets and needs obs['T_base_cam'] (4, 4), the "
                             "main camera pose in the robot base frame, to return them in the "
                             "camera frame; the observation has no such key")
        T = np.asarray(T, np.float64)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise ValueError(f"obs['T_base_cam'] must be a finite (4, 4) matrix, got {T.shape}")
        return T

    def _prefix(self, obs: dict, T_base_cam) -> tuple[dict | None, int]:
        pre = obs.get("prefix")
        if not pre:
            return None, 0
        lens = {s: np.asarray(pre[s]).shape[0] for s in self.streams if s in pre}
        if set(lens) != set(self.streams) or len(set(lens.values())) != 1:
            raise ValueError(f"prefix must give the same number of steps for every active "
                             f"stream {self.streams}, got {lens}")
        P = next(iter(lens.values()))
        if not 0 < P < self.cfg.model.horizon:
            raise ValueError(f"prefix length must be in 1..{self.cfg.model.horizon - 1}, got {P}")
        tc = self.cfg.train
        trained = (tc.prefix_min, tc.prefix_max) if tc.p_prefix > 0 else None
        if (trained is None or not trained[0] <= P <= trained[1]) and P not in self._warned_prefix:
            # allowed (a user may probe it), but the model never saw such a prefix in training
            self._warned_prefix.add(P)
            seen = "no prefix (p_prefix = 0)" if trained is None else f"{trained[0]}..{trained[1]}"
            warnings.warn(f"prefix length {P} is outside what this checkpoint trained with "
                          f"({seen}); its chunks may not continue the committed motion",
                          stacklevel=3)
        lay = self.layout
        fulls = {}
        for s in self.streams:
            a = np.asarray(pre[s], np.float32)
            d, k = lay.dim(s), lay.act[s]
            if a.ndim != 2 or a.shape[1] not in (k, d):
                raise ValueError(f"prefix[{s!r}] must have {k} or {d} columns, got "
                                 f"{a.shape[1] if a.ndim == 2 else a.shape}")
            if s == "manip" and T_base_cam is not None:  # camera frame -> the model's base frame
                a = a.copy()
                a[:, :k] = eef_change_frame(a[:, :k], T_base_cam)
            if a.shape[1] == k:
                full = np.zeros((P, d), np.float32)
                full[:, :k] = self.stats.norm(s, np.pad(a, ((0, 0), (0, d - k))))[:, :k]
                if s in self._last:
                    full[:, k:] = self._last[s][:P, k:]
            else:
                full = self.stats.norm(s, a)
            fulls[s] = full
        out = {}
        for s, full in fulls.items():
            pad = np.zeros((self.cfg.model.horizon, lay.row_dim(s)), np.float32)
            pad[:P] = lay.to_row(s, full)
            o = other_stream(s)
            if lay.joint and o in fulls:  # a row's other slice holds that stream's prefix, as joint sampling trained it
                lay.put(s, o, pad[:P], fulls[o])
            out[s] = torch.from_numpy(pad)[None].to(self.device)
        return out, P

    @torch.no_grad()
    def infer(self, obs: dict) -> dict:
        if not isinstance(obs, dict):
            raise ValueError(f"obs must be a dict, got {type(obs).__name__}")
        hw = self.cfg.tokenizer.canvas_hw
        lay = self.layout
        counts = {s: (1 if s in self.streams else 0) for s in pack_order()}
        rows = [s for s in pack_order() if counts[s]]
        # mobile manipulation: the nav row sees the wrist panels too (ModelConfig.nav_wrists)
        nav_wrists = self.cfg.model.nav_wrists and "manip" in self.streams
        canv = np.stack([obs_canvas(obs, s, hw, nav_wrists=nav_wrists) for s in rows])  # (B, H, W, 3)
        frame = frames_to_float(torch.from_numpy(canv), hw).to(self.device)  # (B, 3, H, W)
        instr = obs.get("instruction", "")
        if not isinstance(instr, str):
            raise ValueError(f"obs['instruction'] must be a str, got {type(instr).__name__}")
        T_base_cam = self._T_base_cam(obs)
        ids, tmask = self.model.text.tokenize([instr] * len(rows))
        st = obs.get("state")
        sv = st is not None
        st = np.zeros(self.cfg.model.state_dim, np.float32) if st is None else \
            np.clip(self.stats.norm("state", _pad_state(st, self.cfg.model.state_dim)), -3, 3)
        state = torch.from_numpy(np.repeat(st[None], len(rows), 0)).to(self.device)
        state_valid = torch.full((len(rows),), sv, dtype=torch.bool, device=self.device)
        Hz = self.cfg.model.horizon
        noise = {s: torch.randn(1, Hz, lay.row_dim(s), generator=self._gen).to(self.device)
                 for s in rows}
        prefix, P = self._prefix(obs, T_base_cam)
        x = self.sampler(counts, frame, ids.to(self.device), tmask.to(self.device), state,
                         state_valid, noise, prefix, P)
        out: dict = {"aux": {}}
        for s in rows:
            y = lay.from_row(s, x[s][0].float().cpu().numpy())  # (H, dim) normalised
            self._last[s] = y
            raw = self.stats.denorm(s, y)
            k = lay.act[s]
            a = raw[:, :k].copy()
            aux, o = {}, k
            for name, w in lay.aux_parts[s]:
                aux[name] = raw[:, o: o + w]
                o += w
            if s == "nav":
                out["nav"] = a.astype(np.float32)
                if "bbox" in aux:
                    out["aux"]["nav_bbox"] = np.clip(aux["bbox"], 0, 1).astype(np.float32)
                if "map_uv" in aux:
                    out["aux"]["nav_map_uv"] = np.clip(aux["map_uv"], 0, 1).astype(np.float32)
            else:
                for arm in range(2):
                    o = 10 * arm
                    a[:, o + 3: o + 9] = rot6d_orthonormalize(a[:, o + 3: o + 9])
                    a[:, o + 9] = np.clip(a[:, o + 9], 0, 1)
                if T_base_cam is not None:  # base-frame prediction -> the env's camera frame
                    a = eef_change_frame(a, np.linalg.inv(T_base_cam))
                out["manip"] = a.astype(np.float32)
                out["aux"]["manip_tracks"] = aux["tracks"].astype(np.float32)
                out["aux"]["manip_vis"] = np.clip(aux["vis"], 0, 1).astype(np.float32)
        return out


def load_policy(checkpoint_dir: str, device: str = "cpu", streams=None, seed: int = 0,
                mode: str = "eager") -> UniWAMPolicy:
    """Load a trained UniWAM checkpoint dir (``uniwam-sim train --out DIR``) as a Policy whose
    sampler runs in ``mode`` (:data:`uniwam_policy.inference.MODES`)."""
    if mode not in MODES:
        raise ValueError(f"sampler mode must be one of {MODES}; got {mode!r}")
    if not os.path.isdir(checkpoint_dir):
        raise ValueError(f"checkpoint dir not found: {checkpoint_dir!r}")
    if torch.device(device).type == "cpu":
        torch.set_flush_denormal(True)
    model, tok, cfg, stats, state = load_checkpoint(checkpoint_dir, device)
    name = f"uniwam-{cfg.name}"
    pol = UniWAMPolicy(model, tok, stats, device=device, streams=streams, seed=seed, mode=mode,
                       name=name)
    pol.metadata.update({"checkpoint": os.path.abspath(checkpoint_dir),
                         "train_step": int(state.get("step", 0))})
    return pol
