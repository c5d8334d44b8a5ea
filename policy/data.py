"""Training data: the episode contract, readers, synthetic episodes, targets and collation.

Data contract (``*.npz`` files written by the simulator's recorders, read with
``np.load(allow_pickle=False)``; strings are stored as 0-d unicode arrays). One control tick =
one frame, 15 Hz.

Navigation episode (``stream="nav"``)::

    frames        uint8   (T, 320, 384, 3)  nav camera (with wrist panels below where nav_wrists)
    base_pose     float32 (T, 3)            world (x, y, theta)
    state         float32 (T, S)            proprioception (S <= ModelConfig.state_dim)
    bbox          float32 (T, 4)            target box (u0, v0, u1, v1) in [0, 1]
    bbox_valid    bool    (T,)
    map_uv        float32 (T, 2)            projected MAP, normalised
    map_uv_valid  bool    (T,)
    instruction   str
    nav_wrists    bool    ()                optional: the frames carry the wrist panels (mobile-
                                            manipulation demos); must equal ModelConfig.nav_wrists;
                                            a ``*.nav.npz`` without it reads as False (an export
                                            from before the field)

Manipulation episode (``stream="manip"``)::

    frames        uint8   (T, 320, 384, 3)  composed canvas (see ``compose_canvas``)
    eef           float32 (T, 20)           per arm [xyz, rot6d (R[:,0], R[:,1]), gripper]
                                            x 2, in the current main camera frame (OpenCV)
    arm_mask      bool    (2,)              which arms exist (absent arm zero-padded)
    tracks        float32 (T, 4)            (u, v) per arm in the main view, normalised
    track_vis     uint8   (T, 2)            1 visible, 2 occluded-but-valid, 0 invalid
    state         float32 (T, S)
    instruction   str
    active        bool    (T,)              optional: the arm moves (for idle/active windows)
    T_base_cam    float32 (T, 4, 4)         optional: main camera pose (OpenCV axes) in the
                                            robot base (root-body) frame; needed by the
                                            ``eef_base`` ablation (``manip_frame="base"``)

Targets of the window starting at frame t (horizon H, report eq. uniwam-aux):

* nav: ``act[i] = SE2(base_pose[t])^-1 * base_pose[t+1+i]`` = (dx, dy, dtheta) in the base
  frame at t; ``aux[i] = [bbox[t+1+i] | map_uv[t+1+i]]`` masked by the valid flags;
* manip: ``act[i] = eef[t+1+i]`` (absent arm masked); ``aux[i] = [tracks[t+1+i] |
  vis[t+1+i]]`` where coordinates count only when visible (code 1) and the visibility flag
  (1.0 visible / 0.0 not) counts wherever the code is not 0;
* positions past the episode end are padding (masked). Video: frames t, t+4, ..., t+32
  (clamped); future latent j is supervised only if all its frames exist.

Ablations (``ModelConfig`` fields, see ``uniwam_policy.variants``):

* ``nav_action="velocity"``: ``act[i] = (v, omega)`` of the tick from frame t+i to t+1+i:
  v = forward displacement in the base frame at t+i times ``CONTROL_HZ`` (m/s; lateral motion
  is dropped, as for a unicycle base), omega = wrapped heading change times ``CONTROL_HZ``
  (rad/s); row i is the command the env's ``velocity`` interface holds during tick i;
* ``nav_aux_bbox=False`` / ``nav_aux_map=False``: the box / MAP dims are removed from the nav
  vector (not zero-weighted): nav aux is ``[map_uv]``, ``[bbox]`` or empty;
* ``manip_frame="base"``: ``act[i] = T_base_cam[t+1+i] * eef[t+1+i]`` (positions and rot6d
  columns mapped into the robot base frame; needs ``T_base_cam``, else ``ValueError``). Like
  the camera-frame targets, each row uses the frame of its own tick (the base is taken as
  static over a chunk, as the manip contract has no base pose).

Normalisation: per-dim q01/q99 (``NormStats``), ``y = 2 (x - q01) / (q99 - q01) - 1``, stored as
JSON with the checkpoint.
"""

from __future__ import annotations

import glob
import json
import math
import os
from collections import OrderedDict
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch

from .config import MANIP_ACT_DIM, UniWAMConfig, other_stream

__all__ = [
    "Episode",
    "EpisodeSource",
    "InMemorySource",
    "from_directory",
    "save_episode",
    "synthetic_episodes",
    "validate_episode",
    "window_targets",
    "Window",
    "NormStats",
    "compute_norm_stats",
    "collate",
    "fake_batch",
    "compose_canvas",
    "obs_canvas",
    "se2_relative",
    "nav_velocities",
    "eef_change_frame",
    "episode_id_of",
    "CONTROL_HZ",
]

CONTROL_HZ = 15.0  # one control tick = one frame

Episode = dict  # str -> np.ndarray | str

NAV_KEYS = ("frames", "base_pose", "state", "bbox", "bbox_valid", "map_uv", "map_uv_valid")
MANIP_KEYS = ("frames", "eef", "arm_mask", "tracks", "track_vis", "state")


class EpisodeSource(Protocol):
    """Anything that yields episodes; ``name``/``weight`` give the source weight alpha_d."""

    name: str
    weight: float

    def __len__(self) -> int: ...
    def __getitem__(self, i: int) -> Episode: ...


class InMemorySource:
    def __init__(self, episodes: Sequence[Episode], name: str = "memory", weight: float = 1.0):
        if weight <= 0:
            raise ValueError(f"source weight must be > 0, got {weight}")
        self.episodes = [validate_episode(e) for e in episodes]
        self.name, self.weight = name, float(weight)

    def __len__(self) -> int:
        return len(self.episodes)

    def __getitem__(self, i: int) -> Episode:
        return self.episodes[i]


def validate_episode(ep: Episode) -> Episode:
    s = ep.get("stream")
    if s not in ("nav", "manip"):
        raise ValueError(f"episode stream must be 'nav' or 'manip', got {s!r}")
    keys = NAV_KEYS if s == "nav" else MANIP_KEYS
    missing = [k for k in keys if k not in ep]
    if missing:
        raise ValueError(f"{s} episode is missing keys {missing}")
    fr = ep["frames"]
    if fr.dtype != np.uint8 or fr.ndim != 4 or fr.shape[-1] != 3:
        raise ValueError(f"frames must be uint8 (T, H, W, 3), got {fr.dtype} {fr.shape}")
    T = fr.shape[0]
    if T < 2:
        raise ValueError(f"episode needs >= 2 frames, got {T}")
    for k in keys[1:]:
        if k == "arm_mask":
            if ep[k].shape != (2,):
                raise ValueError(f"arm_mask must have shape (2,), got {ep[k].shape}")
            continue
        if ep[k].shape[0] != T:
            raise ValueError(f"{k} has {ep[k].shape[0]} rows but frames has {T}")
    if "T_base_cam" in ep and np.shape(ep["T_base_cam"]) != (T, 4, 4):
        raise ValueError(f"T_base_cam must have shape ({T}, 4, 4), got "
                         f"{np.shape(ep['T_base_cam'])}")
    if not isinstance(ep.get("instruction", ""), str):
        raise ValueError("instruction must be a str")
    return ep


def save_episode(path: str, ep: Episode) -> None:
    """Write one episode as ``.npz`` (no pickle: strings become 0-d unicode arrays)."""
    validate_episode(ep)
    arrays = {k: (np.array(v) if isinstance(v, str) else np.asarray(v)) for k, v in ep.items()}
    np.savez_compressed(path, **arrays)


CACHE_ENV = "UNIWAM_DATA_CACHE_GB"
DEFAULT_CACHE_GB = 8.0


def _cache_budget(cache_bytes: int | None = None) -> int:
    """The frame-cache budget of a directory source in bytes: ``cache_bytes`` when given, else
    ``$UNIWAM_DATA_CACHE_GB`` GiB (default 8 GiB); 0 keeps nothing."""
    if cache_bytes is None:
        raw = os.environ.get(CACHE_ENV, "").strip()
        try:
            gb = float(raw) if raw else DEFAULT_CACHE_GB
        except ValueError:
            gb = float("nan")
        if not (math.isfinite(gb) and gb >= 0):
            raise ValueError(f"{CACHE_ENV} must be a number of GiB >= 0 (e.g. 8 or 0.5); got {raw!r}")
        return int(gb * 2**30)
    if isinstance(cache_bytes, bool) or not isinstance(cache_bytes, int) or cache_bytes < 0:
        raise ValueError(f"cache_bytes must be an int >= 0 or None; got {cache_bytes!r}")
    return cache_bytes


def _episode_nbytes(ep: Episode) -> int:
    """Bytes an episode holds in memory: the sum of its arrays' ``nbytes``."""
    return sum(v.nbytes for v in ep.values() if isinstance(v, np.ndarray))


class _DirSource:
    """npz episodes of a directory, loaded on first access and kept in a least-recently-used
    cache of at most ``cache_bytes`` bytes (see :func:`from_directory`)."""

    def __init__(self, path: str, weight: float = 1.0, cache_bytes: int | None = None):
        self.files = sorted(glob.glob(os.path.join(path, "**", "*.npz"), recursive=True))
        if not self.files:
            raise ValueError(f"no *.npz episodes under {path!r}")
        self.name, self.weight = os.path.basename(os.path.normpath(path)), weight
        self.root = path
        self.cache_bytes = _cache_budget(cache_bytes)
        self._cache: OrderedDict[int, Episode] = OrderedDict()  # least recently used first
        self._cached_bytes = 0

    def __len__(self) -> int:
        return len(self.files)

    def _load(self, i: int) -> Episode:
        with np.load(self.files[i], allow_pickle=False) as z:
            ep = {k: z[k] for k in z.files}
        for k in ("stream", "instruction", "episode_id"):
            if k in ep:
                ep[k] = str(ep[k])
        ep.setdefault("episode_id", episode_id_of(self.files[i], self.root))
        if self.files[i].endswith(".nav.npz") and ep.get("stream") == "nav":
            # a demo export's nav stream from before the field composed the nav view alone
            ep.setdefault("nav_wrists", np.array(False))
        return validate_episode(ep)

    def __getitem__(self, i: int) -> Episode:
        if i in self._cache:
            self._cache.move_to_end(i)
            return self._cache[i]
        ep = self._load(i)
        n = _episode_nbytes(ep)
        if n <= self.cache_bytes:  # a larger episode is returned but not kept
            self._cache[i] = ep
            self._cached_bytes += n
            while self._cached_bytes > self.cache_bytes:
                _, old = self._cache.popitem(last=False)
                self._cached_bytes -= _episode_nbytes(old)
        return ep


def episode_id_of(file: str, root: str) -> str:
    """The trajectory id of an npz episode file: its path below ``root`` without the stream
    suffix, so ``task/000003.nav.npz`` and ``task/000003.manip.npz`` (the two streams the demo
    export writes for one mobile-manipulation trajectory) share the id ``task/000003``."""
    rel = os.path.relpath(file, root)
    for suffix in (".nav.npz", ".manip.npz", ".npz"):
        if rel.endswith(suffix):
            return rel[: -len(suffix)]
    return rel


def from_directory(path: str, weight: float = 1.0, cache_bytes: int | None = None) -> EpisodeSource:
    """Episodes from ``path/**/*.npz`` (see the data contract above), loaded on first access.

    Loaded episodes are kept in a least-recently-used cache of at most ``cache_bytes`` bytes,
    counted as the sum of their arrays' ``nbytes`` (None: ``$UNIWAM_DATA_CACHE_GB`` GiB, default
    8 GiB; 0 keeps none; the budget is per source, so a run over several directories may hold
    their sum). When it is full the least recently read episode is dropped and read
    from disk again when next asked for; an episode larger than the whole budget is returned but
    not kept. Episodes are read-only: an evicted one is reloaded as a new dict, so callers must
    not change the dict or its arrays, nor rely on its identity.
    """
    if not os.path.isdir(path):
        raise ValueError(f"data directory not found: {path!r}")
    return _DirSource(path, weight, cache_bytes)


# --------------------------------------------------------------------------------------------
# geometry / targets
# --------------------------------------------------------------------------------------------
def se2_relative(p0: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Pose(s) p (..., 3) expressed in the frame of p0 (3,): (dx, dy, dtheta)."""
    d = p[..., :2] - p0[:2]
    c, s = math.cos(p0[2]), math.sin(p0[2])
    dx = c * d[..., 0] + s * d[..., 1]
    dy = -s * d[..., 0] + c * d[..., 1]
    dth = (p[..., 2] - p0[2] + np.pi) % (2 * np.pi) - np.pi
    return np.stack([dx, dy, dth], -1).astype(np.float32)


@dataclass
class Window:
    stream: str
    frames: np.ndarray  # (n_frames, H, W, 3) uint8
    video_valid: np.ndarray  # (n_future_latents,) bool
    target: np.ndarray  # (H, dim) float32 raw units (act | aux)
    valid: np.ndarray  # (H, dim) bool
    state: np.ndarray  # (S,) float32
    instruction: str
    # joint sampling of a paired trajectory: the other stream's raw targets and validity at
    # the same start frame (H, dim_other); None for a window of one stream only
    partner_target: np.ndarray | None = None
    partner_valid: np.ndarray | None = None


def _frame_idx(t: int, T: int, cfg: UniWAMConfig) -> tuple[np.ndarray, np.ndarray]:
    tk = cfg.tokenizer
    idx = t + tk.frame_stride * np.arange(tk.n_frames)
    ok = idx < T
    lat_ok = np.array([ok[1 + j * tk.temporal_stride: 1 + (j + 1) * tk.temporal_stride].all()
                       for j in range(tk.n_latents - 1)], bool)
    return np.minimum(idx, T - 1), lat_ok


def nav_velocities(base_pose: np.ndarray, t: int, H: int,
                   hz: float = CONTROL_HZ) -> tuple[np.ndarray, np.ndarray]:
    """(v m/s, omega rad/s) of the H ticks after frame t -> ((H, 2) float32, (H,) valid).

    Tick i goes from frame t+i to t+1+i: v is its forward displacement in the base frame at
    t+i, omega its wrapped heading change, both times ``hz``. Ticks past the end are invalid.
    """
    p = np.asarray(base_pose, np.float64)
    T = p.shape[0]
    a = np.minimum(t + np.arange(H), T - 1)
    b = np.minimum(t + 1 + np.arange(H), T - 1)
    d = p[b, :2] - p[a, :2]
    v = (np.cos(p[a, 2]) * d[:, 0] + np.sin(p[a, 2]) * d[:, 1]) * hz
    w = ((p[b, 2] - p[a, 2] + np.pi) % (2 * np.pi) - np.pi) * hz
    return np.stack([v, w], -1).astype(np.float32), t + 1 + np.arange(H) < T


def eef_change_frame(eef: np.ndarray, T_new_old: np.ndarray) -> np.ndarray:
    """(..., 20) EEF vectors [xyz, rot6d, gripper] x 2 arms expressed in frame "old" -> the same
    poses in frame "new"; ``T_new_old`` (..., 4, 4) is the pose of "old" in "new" (e.g.
    ``T_base_cam`` maps camera-frame vectors into the base frame). Grippers are unchanged."""
    x = np.asarray(eef, np.float64)
    T = np.asarray(T_new_old, np.float64)
    R, p = T[..., :3, :3], T[..., :3, 3]
    out = x.copy()
    for arm in range(2):
        o = 10 * arm
        for a, b in ((o, o + 3), (o + 3, o + 6), (o + 6, o + 9)):
            out[..., a:b] = np.einsum("...ij,...j->...i", R, x[..., a:b])
        out[..., o: o + 3] += p
    return out.astype(np.float32)


def window_targets(ep: Episode, t: int, H: int,
                   cfg=None) -> tuple[np.ndarray, np.ndarray]:
    """Raw (H, act+aux) targets and validity of the window starting at frame ``t``.

    ``cfg`` (``UniWAMConfig`` or ``ModelConfig``; None = defaults) selects the ablations of the
    module docstring (velocity actions, removed nav aux dims, base-frame EEF targets).
    """
    m = getattr(cfg, "model", cfg)
    nav_action = getattr(m, "nav_action", "pose")
    T = ep["frames"].shape[0]
    fut = t + 1 + np.arange(H)
    inside = fut < T
    f = np.minimum(fut, T - 1)
    if ep["stream"] == "nav":
        if nav_action == "velocity":
            act, ok = nav_velocities(ep["base_pose"], t, H)  # (H, 2)
            v_act = np.repeat(ok[:, None], 2, 1)
        else:
            act = se2_relative(ep["base_pose"][t].astype(np.float64), ep["base_pose"][f])  # (H, 3)
            v_act = np.repeat(inside[:, None], act.shape[1], 1)
        aux, v_aux = [], []
        if getattr(m, "nav_aux_bbox", True):
            aux.append(ep["bbox"][f].astype(np.float32))  # (H, 4)
            v_aux.append(np.repeat((ep["bbox_valid"][f] & inside)[:, None], 4, 1))
        if getattr(m, "nav_aux_map", True):
            aux.append(ep["map_uv"][f].astype(np.float32))  # (H, 2)
            v_aux.append(np.repeat((ep["map_uv_valid"][f] & inside)[:, None], 2, 1))
        aux = np.concatenate(aux, -1) if aux else np.zeros((H, 0), np.float32)
        v_aux = np.concatenate(v_aux, -1) if v_aux else np.zeros((H, 0), bool)
    else:
        act = ep["eef"][f].astype(np.float32)  # (H, 20)
        if getattr(m, "manip_frame", "camera") == "base":
            if "T_base_cam" not in ep:
                raise ValueError(
                    "manip_frame='base' (variant eef_base) needs the manip episode key "
                    "'T_base_cam' float32 (T, 4, 4), the main camera pose in the robot base "
                    "frame; this episode has none (re-export the demos with it)")
            act = eef_change_frame(act, np.asarray(ep["T_base_cam"])[f])
        arm = np.asarray(ep["arm_mask"], bool)
        v_act = inside[:, None] & np.repeat(arm, MANIP_ACT_DIM // 2)[None]
        code = np.asarray(ep["track_vis"])[f].astype(np.int64)  # (H, 2)
        vis = (code == 1).astype(np.float32)
        aux = np.concatenate([ep["tracks"][f].astype(np.float32), vis], -1)  # (H, 6)
        uv_ok = (code == 1) & arm[None] & inside[:, None]  # (H, 2)
        v_aux = np.concatenate([np.repeat(uv_ok, 2, 1),
                                (code != 0) & arm[None] & inside[:, None]], 1)
        act = np.where(v_act, act, 0.0).astype(np.float32)
        aux = np.where(v_aux, aux, 0.0).astype(np.float32)
    return np.concatenate([act, aux], -1), np.concatenate([v_act, v_aux], -1)


def make_window(ep: Episode, t: int, cfg: UniWAMConfig, partner: Episode | None = None) -> Window:
    """The window of ``ep`` starting at frame ``t``; ``partner`` (the other stream's episode of
    the same trajectory, frame-aligned) adds its targets at ``t`` (joint sampling)."""
    T = ep["frames"].shape[0]
    if not 0 <= t < T:
        raise ValueError(f"window start {t} outside episode of length {T}")
    if "nav_wrists" in ep and bool(ep["nav_wrists"]) != cfg.model.nav_wrists:
        have = "with" if bool(ep["nav_wrists"]) else "without"
        raise ValueError(f"episode {ep.get('episode_id', '?')!r} has nav frames {have} wrist panels but the model "
                         f"config has nav_wrists={cfg.model.nav_wrists} (ModelConfig.nav_wrists); the policy composes "
                         f"its nav canvas by that flag, so the frames must match it: train a config with "
                         f"nav_wrists={bool(ep['nav_wrists'])} or export the demos with the matching layout")
    fi, lat_ok = _frame_idx(t, T, cfg)
    H = cfg.model.horizon
    tgt, val = window_targets(ep, t, H, cfg)
    p_tgt = p_val = None
    if partner is not None:
        if partner["stream"] == ep["stream"] or partner["frames"].shape[0] != T:
            raise ValueError(f"a partner episode must be the other stream with the same {T} frames; "
                             f"got stream {partner['stream']!r} with {partner['frames'].shape[0]}")
        p_tgt, p_val = window_targets(partner, t, H, cfg)
    return Window(ep["stream"], ep["frames"][fi], lat_ok, tgt, val,
                  np.asarray(ep["state"][t], np.float32), str(ep.get("instruction", "")), p_tgt, p_val)


# --------------------------------------------------------------------------------------------
# normalisation
# --------------------------------------------------------------------------------------------
@dataclass
class NormStats:
    q01: dict[str, np.ndarray]  # stream -> (dim,), plus "state" -> (state_dim,)
    q99: dict[str, np.ndarray]

    def norm(self, key: str, x: np.ndarray) -> np.ndarray:
        lo, hi = self.q01[key], self.q99[key]
        return (2.0 * (x - lo) / np.maximum(hi - lo, 1e-6) - 1.0).astype(np.float32)

    def denorm(self, key: str, y: np.ndarray) -> np.ndarray:
        lo, hi = self.q01[key], self.q99[key]
        return ((y + 1.0) * 0.5 * np.maximum(hi - lo, 1e-6) + lo).astype(np.float32)

    def to_json(self) -> dict:
        return {"q01": {k: v.tolist() for k, v in self.q01.items()},
                "q99": {k: v.tolist() for k, v in self.q99.items()}}

    @classmethod
    def from_json(cls, d: dict) -> NormStats:
        return cls({k: np.asarray(v, np.float32) for k, v in d["q01"].items()},
                   {k: np.asarray(v, np.float32) for k, v in d["q99"].items()})

    def save(self, path: str) -> None:
        with open(path, "w") as f:
            json.dump(self.to_json(), f)

    @classmethod
    def load(cls, path: str) -> NormStats:
        with open(path) as f:
            return cls.from_json(json.load(f))


def _pad_state(s: np.ndarray, dim: int) -> np.ndarray:
    s = np.asarray(s, np.float32).reshape(-1)
    if s.shape[0] > dim:
        raise ValueError(f"state has {s.shape[0]} dims > ModelConfig.state_dim {dim}")
    out = np.zeros(dim, np.float32)
    out[: s.shape[0]] = s
    return out


def compute_norm_stats(sources: Sequence[EpisodeSource], cfg: UniWAMConfig,
                       max_windows: int = 4000, seed: int = 0) -> NormStats:
    from .model import action_layout

    lay = action_layout(cfg)
    rng = np.random.default_rng(seed)
    vals: dict[str, list] = {"nav": [], "manip": [], "state": []}
    masks: dict[str, list] = {"nav": [], "manip": []}
    H = cfg.model.horizon
    for src in sources:
        for i in range(len(src)):
            ep = src[i]
            T = ep["frames"].shape[0]
            starts = rng.permutation(T - 1)[: max(1, max_windows // max(1, len(src)))]
            for t in starts:
                tgt, val = window_targets(ep, int(t), H, cfg)
                vals[ep["stream"]].append(tgt)
                masks[ep["stream"]].append(val)
                vals["state"].append(_pad_state(ep["state"][t], cfg.model.state_dim)[None])
    q01, q99 = {}, {}
    for s in ("nav", "manip"):
        d = lay.dim(s)
        lo, hi = -np.ones(d, np.float32), np.ones(d, np.float32)
        if vals[s]:
            x = np.concatenate(vals[s]).reshape(-1, d)
            m = np.concatenate(masks[s]).reshape(-1, d)
            for j in range(d):
                col = x[m[:, j], j]
                if col.size:
                    lo[j], hi[j] = np.quantile(col, 0.01), np.quantile(col, 0.99)
                    if hi[j] - lo[j] < 1e-4:  # constant feature: keep a unit range
                        lo[j], hi[j] = lo[j] - 0.5, hi[j] + 0.5
        q01[s], q99[s] = lo, hi
    st = np.concatenate(vals["state"]) if vals["state"] else np.zeros((1, cfg.model.state_dim))
    lo, hi = np.quantile(st, 0.01, 0), np.quantile(st, 0.99, 0)
    small = hi - lo < 1e-4
    lo, hi = np.where(small, lo - 0.5, lo), np.where(small, hi + 0.5, hi)
    q01["state"], q99["state"] = lo.astype(np.float32), hi.astype(np.float32)
    return NormStats(q01, q99)


# --------------------------------------------------------------------------------------------
# collation
# --------------------------------------------------------------------------------------------
def collate(windows: Sequence[Window], cfg: UniWAMConfig, stats: NormStats) -> dict:
    """Pack windows into one batch, manipulation rows first (report eq. batch-packing).

    Returns: ``counts`` {stream: B_s}; ``frames`` uint8 (B, n_frames, H, W, 3); ``video_valid``
    (B, Lf) bool; ``instruction`` list[str]; ``state`` (B, S); ``state_valid`` (B,);
    ``target_<s>`` (B_s, H, dim_s) normalised; ``valid_<s>`` (B_s, H, dim_s) bool.
    """
    from .model import action_layout, pack_order

    lay = action_layout(cfg)
    by = {s: [w for w in windows if w.stream == s] for s in pack_order()}
    rows = by["manip"] + by["nav"]
    if not rows:
        raise ValueError("empty batch")
    out: dict = {"counts": {s: len(by[s]) for s in pack_order()}}
    out["frames"] = torch.from_numpy(np.stack([w.frames for w in rows]))
    out["video_valid"] = torch.from_numpy(np.stack([w.video_valid for w in rows]))
    out["instruction"] = [w.instruction for w in rows]
    st = np.stack([stats.norm("state", _pad_state(w.state, cfg.model.state_dim)) for w in rows])
    out["state"] = torch.from_numpy(np.clip(st, -3, 3))
    out["state_valid"] = torch.ones(len(rows), dtype=torch.bool)
    H = cfg.model.horizon
    for s in pack_order():
        if by[s]:
            tgt = np.stack([stats.norm(s, w.target) for w in by[s]])
            val = np.stack([w.valid for w in by[s]])
            out[f"target_{s}"] = torch.from_numpy(np.where(val, np.clip(tgt, -5, 5), 0.0)
                                                  .astype(np.float32))
            out[f"valid_{s}"] = torch.from_numpy(val)
        else:
            out[f"target_{s}"] = torch.zeros(0, H, lay.dim(s))
            out[f"valid_{s}"] = torch.zeros(0, H, lay.dim(s), dtype=torch.bool)
    if lay.joint and any(w.partner_target is not None for w in rows):
        # rows of the joint-vector layouts carry the other stream's targets of their
        # trajectory where joint sampling paired them (zeros / invalid elsewhere)
        for s in pack_order():
            o = other_stream(s)
            tgt = np.zeros((len(by[s]), H, lay.dim(o)), np.float32)
            val = np.zeros((len(by[s]), H, lay.dim(o)), bool)
            for i, w in enumerate(by[s]):
                if w.partner_target is not None:
                    val[i] = w.partner_valid
                    tgt[i] = np.where(w.partner_valid, np.clip(stats.norm(o, w.partner_target), -5, 5), 0.0)
            out[f"partner_target_{s}"] = torch.from_numpy(tgt)
            out[f"partner_valid_{s}"] = torch.from_numpy(val)
    return out


def fake_batch(cfg: UniWAMConfig, b_nav: int = 2, b_manip: int = 2, seed: int = 0) -> dict:
    """Random batch in the ``collate`` format (random pixels and targets, everything valid)."""
    from .model import action_layout

    lay = action_layout(cfg)
    g = torch.Generator().manual_seed(seed)
    h, w = cfg.tokenizer.canvas_hw
    B, H = b_nav + b_manip, cfg.model.horizon
    if B == 0:
        raise ValueError("fake_batch needs at least one row")
    out: dict = {"counts": {"manip": b_manip, "nav": b_nav}}
    out["frames"] = torch.randint(0, 256, (B, cfg.tokenizer.n_frames, h, w, 3), generator=g,
                                  dtype=torch.uint8)
    out["video_valid"] = torch.ones(B, cfg.n_future_latents, dtype=torch.bool)
    out["instruction"] = ["pick up the cup"] * b_manip + ["go to the table"] * b_nav
    out["state"] = torch.randn(B, cfg.model.state_dim, generator=g)
    out["state_valid"] = torch.ones(B, dtype=torch.bool)
    for s, n in (("manip", b_manip), ("nav", b_nav)):
        out[f"target_{s}"] = torch.randn(n, H, lay.dim(s), generator=g).clamp(-1, 1)
        out[f"valid_{s}"] = torch.ones(n, H, lay.dim(s), dtype=torch.bool)
    return out


# --------------------------------------------------------------------------------------------
# canvases (shared by the simulator's recorders and by Policy.infer)
# --------------------------------------------------------------------------------------------
def _resize(img: np.ndarray, h: int, w: int) -> np.ndarray:
    """Nearest-neighbour resize (numpy only) of (H, W, 3) uint8."""
    if img.shape[:2] == (h, w):
        return img
    ys = (np.arange(h) * img.shape[0] / h).astype(int)
    xs = (np.arange(w) * img.shape[1] / w).astype(int)
    return img[ys][:, xs]


def compose_canvas(main: np.ndarray, wrists: Sequence[np.ndarray] = (),
                   hw: tuple[int, int] = (320, 384)) -> np.ndarray:
    """Main view on top (3/4 of the height), wrist panels side by side below; (H, W, 3) uint8.

    Without wrist views the main view fills the canvas.
    """
    H, W = hw
    if main.dtype != np.uint8 or main.ndim != 3:
        raise ValueError(f"main view must be uint8 (H, W, 3), got {main.dtype} {main.shape}")
    if not wrists:
        return _resize(main, H, W)
    top = (H * 3) // 4
    canvas = np.zeros((H, W, 3), np.uint8)
    canvas[:top] = _resize(main, top, W)
    pw = W // len(wrists)
    for i, wv in enumerate(wrists):
        canvas[top:, i * pw: (i + 1) * pw] = _resize(wv, H - top, pw)
    return canvas


WRIST_ROLES = ("wrist_left", "wrist_right", "wrist")  # panel order, left to right


def obs_canvas(obs: dict, stream: str, hw: tuple[int, int], *, nav_wrists: bool = False) -> np.ndarray:
    """Canvas of ``stream`` from an env observation dict (see ``uniwam_policy.Policy``).

    manip: the manipulation (or main) view with the wrist panels below; nav: the nav view alone,
    or with ``nav_wrists`` the nav view with the wrist panels below (mobile manipulation, where
    the report's nav stream also observes the wrist cameras; the images must include them).
    """
    imgs = obs.get("images")
    if not isinstance(imgs, dict) or not imgs:
        raise ValueError("obs['images'] must be a non-empty dict of role -> uint8 image")
    wrists = [imgs[r] for r in WRIST_ROLES if r in imgs]
    if stream == "nav":
        if "nav" not in imgs:
            raise ValueError(f"nav stream needs an 'nav' image; got roles {sorted(imgs)}")
        if nav_wrists and not wrists:
            raise ValueError(f"a nav canvas with wrist panels needs a wrist image ({', '.join(WRIST_ROLES)}); "
                             f"got roles {sorted(imgs)}")
        return compose_canvas(imgs["nav"], wrists if nav_wrists else (), hw)
    main = imgs.get("manip", imgs.get("main"))
    if main is None:
        raise ValueError(f"manip stream needs a 'manip' or 'main' image; got {sorted(imgs)}")
    return compose_canvas(main, wrists, hw)


# --------------------------------------------------------------------------------------------
# synthetic episodes with learnable structure
# --------------------------------------------------------------------------------------------
def _disc(img: np.ndarray, cx: float, cy: float, r: float, color) -> None:
    H, W = img.shape[:2]
    x0, x1 = max(int(cx - r), 0), min(int(cx + r) + 1, W)
    y0, y1 = max(int(cy - r), 0), min(int(cy + r) + 1, H)
    if x0 >= x1 or y0 >= y1:
        return
    yy, xx = np.mgrid[y0:y1, x0:x1]
    m = (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r
    img[y0:y1, x0:x1][m] = color


_COLORS = {"red": (220, 40, 40), "green": (40, 200, 60), "blue": (50, 80, 230)}


def _nav_episode(rng: np.random.Generator, T: int, hw: tuple[int, int]) -> Episode:
    """Base drives toward a coloured goal disc. The disc's image column encodes the bearing,
    its size the distance; the policy must turn toward it and advance (unicycle controller)."""
    H, W = hw
    fov = math.radians(90)
    goal = rng.uniform([2.0, -2.0], [4.0, 2.0])
    pose = np.array([0.0, 0.0, rng.uniform(-0.6, 0.6)])
    name = rng.choice(list(_COLORS))
    dt = 1 / 15
    poses, frames, bbox, bvalid, muv, mvalid = [], [], [], [], [], []
    for _ in range(T):
        poses.append(pose.copy())
        rel = se2_relative(pose, np.array([goal[0], goal[1], 0.0]))
        dist, bearing = float(np.hypot(rel[0], rel[1])), float(math.atan2(rel[1], rel[0]))
        img = np.empty((H, W, 3), np.uint8)
        img[: H // 2] = (200, 200, 210)  # wall
        img[H // 2:] = (120, 110, 100)  # floor
        u = 0.5 - bearing / fov  # image column of the goal, normalised
        r = float(np.clip(60.0 / max(dist, 0.3), 6, 90))
        cy = H * 0.5
        vis = abs(bearing) < fov / 2
        if vis:
            _disc(img, u * W, cy, r, _COLORS[name])
        frames.append(img)
        bbox.append([u - r / W, (cy - r) / H, u + r / W, (cy + r) / H])
        bvalid.append(vis)
        mv = H * (0.5 + min(0.5, 0.6 / max(dist, 0.2)))  # floor point in front of the goal
        muv.append([u, mv / H])
        mvalid.append(vis and dist > 0.4)
        # controller
        v = min(0.6, 0.8 * max(dist - 0.5, 0.0))
        w = float(np.clip(1.5 * bearing, -1.0, 1.0))
        pose = pose + np.array([v * math.cos(pose[2]) * dt, v * math.sin(pose[2]) * dt, w * dt])
    poses = np.asarray(poses, np.float32)
    state = np.concatenate([np.zeros((T, 2), np.float32), np.ones((T, 1), np.float32)], 1)
    return {
        "stream": "nav", "frames": np.stack(frames), "base_pose": poses, "state": state,
        "bbox": np.clip(np.asarray(bbox, np.float32), 0, 1), "bbox_valid": np.asarray(bvalid),
        "map_uv": np.clip(np.asarray(muv, np.float32), 0, 1),
        "map_uv_valid": np.asarray(mvalid), "instruction": f"go to the {name} ball",
    }


def _rot6d_identity() -> np.ndarray:
    return np.array([1, 0, 0, 0, 1, 0], np.float32)


def _manip_episode(rng: np.random.Generator, T: int, hw: tuple[int, int]) -> Episode:
    """End effector(s) reach toward a target disc drawn on the canvas, then close the gripper.
    Positions live in a camera frame with a fixed pinhole projection, so the image (target and
    current gripper markers) determines the future end-effector trajectory."""
    H, W = hw
    fx, cx0, cy0 = 300.0, W / 2, H * 0.375
    two = rng.random() < 0.5
    arm_mask = np.array([True, two])
    tgt = np.stack([rng.uniform([-0.25, -0.15, 0.6], [0.25, 0.15, 0.9]) for _ in range(2)])
    pos = np.stack([rng.uniform([-0.3, 0.1, 0.5], [0.3, 0.2, 0.8]) for _ in range(2)])
    grip = np.zeros(2)
    name = rng.choice(list(_COLORS))
    eef, tracks, vis, frames, active = [], [], [], [], []
    for _ in range(T):
        img = np.full((H, W, 3), 90, np.uint8)
        row, trk, code = [], [], []
        for a in range(2):
            row += list(pos[a]) + list(_rot6d_identity()) + [grip[a]]
            u = (fx * pos[a, 0] / pos[a, 2] + cx0) / W
            v = (fx * pos[a, 1] / pos[a, 2] + cy0) / H
            trk += [u, v]
            ok = arm_mask[a] and 0 <= u < 1 and 0 <= v < 1
            code.append(1 if ok else 0)
        for a in range(2):
            if arm_mask[a]:
                tu = fx * tgt[a, 0] / tgt[a, 2] + cx0
                tv = fx * tgt[a, 1] / tgt[a, 2] + cy0
                _disc(img, tu, tv, 14, _COLORS[name])
                u, v = trk[2 * a] * W, trk[2 * a + 1] * H
                _disc(img, u, v, 8, (255, 255, 255) if grip[a] < 0.5 else (255, 220, 0))
        frames.append(img)
        eef.append(row)
        tracks.append(trk)
        vis.append(code)
        moving = False
        for a in range(2):
            d = tgt[a] - pos[a]
            n = np.linalg.norm(d)
            if n > 0.02:
                pos[a] = pos[a] + d / n * min(n, 0.02)
                moving = True
            elif grip[a] < 1:
                grip[a] = min(1.0, grip[a] + 0.2)
                moving = True
        active.append(moving)
    eef = np.asarray(eef, np.float32)
    eef[:, 10:] *= float(two)  # absent arm zero-padded
    state = np.concatenate([eef[:, [0, 1, 2, 9]], np.zeros((T, 1), np.float32)], 1)
    return {
        "stream": "manip", "frames": np.stack(frames), "eef": eef, "arm_mask": arm_mask,
        "tracks": np.asarray(tracks, np.float32), "track_vis": np.asarray(vis, np.uint8),
        "state": state, "instruction": f"touch the {name} disc", "active": np.asarray(active),
        "T_base_cam": np.repeat(_SYNTH_T_BASE_CAM[None], T, 0),
    }


def _synthetic_T_base_cam() -> np.ndarray:
    """A fixed head camera 1.2 m above the base origin, 0.1 m forward, pitched 30 deg down
    (base: x forward, y left, z up; camera: OpenCV x right, y down, z forward)."""
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    z = np.array([c, 0.0, -s])  # optical axis
    x = np.array([0.0, -1.0, 0.0])  # image right = base right
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    T[:3, 3] = [0.1, 0.0, 1.2]
    return T.astype(np.float32)


_SYNTH_T_BASE_CAM = _synthetic_T_base_cam()


def synthetic_episodes(n_nav: int = 4, n_manip: int = 4, T: int = 48, seed: int = 0,
                       hw: tuple[int, int] = (320, 384), paired: bool = False) -> list[Episode]:
    """Deterministic synthetic episodes of both streams (see ``_nav_episode``/``_manip_episode``).

    ``paired``: nav episode i and manip episode i share ``episode_id`` ``syn<i>``, standing in for
    the two streams of one mobile-manipulation trajectory (needs ``n_nav == n_manip``)."""
    if T < 2:
        raise ValueError(f"T must be >= 2, got {T}")
    if paired and n_nav != n_manip:
        raise ValueError(f"paired synthetic episodes need n_nav == n_manip, got {n_nav} and {n_manip}")
    rng = np.random.default_rng(seed)
    eps = [_nav_episode(rng, T, hw) for _ in range(n_nav)]
    eps += [_manip_episode(rng, T, hw) for _ in range(n_manip)]
    if paired:
        for i, e in enumerate(eps):
            e["episode_id"] = f"syn{i % n_nav}"
    return [validate_episode(e) for e in eps]


def iter_windows(src: EpisodeSource) -> Iterator[tuple[int, int]]:
    for i in range(len(src)):
        for t in range(src[i]["frames"].shape[0] - 1):
            yield i, t
