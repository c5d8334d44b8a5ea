"""MAP-Data episodes as training data: MCAP -> the policy's nav-episode contract, windows, npz.

:func:`load_episode` reads one episode MCAP into the contract of ``policy/data.py`` (nav stream)::

    stream "nav", frames uint8 (T, H, W, 3), base_pose float32 (T, 3), state float32 (T, S),
    bbox float32 (T, 4) in [0, 1], bbox_valid bool (T,), map_uv float32 (T, 2) (clipped to
    [0, 1]), map_uv_valid bool (T,), instruction str (the episode's chosen one of five)

plus ``actions`` float32 (T-1, 3) (executed increments frame t -> t+1) and ``meta`` (the
``/episode`` message) when ``extras=True``.

:class:`MapDataWindows` is a torch ``Dataset`` of training windows: for start frame t,
``frames`` (n_obs, H, W, 3) at t - obs_stride*(n_obs-1) .. t (clamped at 0), ``actions``
(horizon, 3) = SE2(pose_t)^-1 * pose_{t+1+i} (the chunk convention), ``action_valid`` (horizon,)
False past the end (padded with the last pose), ``aux`` (horizon, 6) [bbox | map_uv] of the future
frames with ``aux_valid`` (horizon, 6), ``state`` (S,), ``instruction``.

:func:`export_npz` writes one ``.npz`` per episode for ``uniwam_policy.data.from_directory``.
"""

from __future__ import annotations

import json
from collections import OrderedDict
from pathlib import Path

import numpy as np

from .. import se2
from ..fileio import process_map
from ..recording import read_episode

__all__ = ["MapDataWindows", "export_npz", "load_episode"]


def load_episode(path, *, extras: bool = False, decode_images: bool = True) -> dict:
    ep = read_episode(path, topics=["/camera/nav/image", "/labels", "/episode", "/action"], decode_images=decode_images)
    t = ep["topics"]
    meta = t["/episode"][0][1]
    labels = [m for _, m in t["/labels"]]
    out = {
        "stream": "nav",
        "base_pose": np.array([m["base_pose"] for m in labels], np.float32),
        "state": np.array([m["state"] for m in labels], np.float32),
        "bbox": np.clip(np.array([m["bbox"] for m in labels], np.float32), 0, 1),
        "bbox_valid": np.array([m["bbox_valid"] for m in labels], bool),
        "map_uv": np.clip(np.array([m["map_uv"] for m in labels], np.float32), 0, 1),
        "map_uv_valid": np.array([m["map_uv_valid"] for m in labels], bool),
        "instruction": str(meta["instructions"][meta["instruction_index"]]),
    }
    if decode_images:
        out["frames"] = np.stack([m["image"] for _, m in t["/camera/nav/image"]])
    if extras:
        out["actions"] = np.array([m["nav"] for _, m in t["/action"]], np.float32)
        out["meta"] = meta
    return out


def _manifest(data_dir) -> list[dict]:
    p = Path(data_dir) / "manifest.jsonl"
    if not p.is_file():
        raise ValueError(f"no manifest.jsonl in {data_dir}")
    return [json.loads(line) for line in p.read_text().splitlines() if line.strip()]


class MapDataWindows:
    """Training windows over a mapdata directory (see the module docstring). ``ids``: optional
    subset of episode ids (e.g. a MAP-Bench split); episodes are decoded lazily, and the
    ``cache_episodes`` most recently used stay decoded (an episode's frames are tens of MB, so a
    whole dataset would not fit in memory; 0 keeps none)."""

    def __init__(self, data_dir, *, horizon: int = 32, n_obs: int = 1, obs_stride: int = 4, ids=None,
                 cache_episodes: int = 32):
        if horizon < 1 or n_obs < 1 or obs_stride < 1:
            raise ValueError(f"horizon, n_obs, obs_stride must be >= 1; got {horizon}, {n_obs}, {obs_stride}")
        if cache_episodes < 0:
            raise ValueError(f"cache_episodes must be >= 0; got {cache_episodes}")
        self.data_dir = Path(data_dir)
        rows = _manifest(data_dir)
        if ids is not None:
            want = set(ids)
            rows = [r for r in rows if r["id"] in want]
        self.rows = sorted(rows, key=lambda r: r["id"])
        self.horizon, self.n_obs, self.obs_stride = horizon, n_obs, obs_stride
        self.index = [(i, t) for i, r in enumerate(self.rows) for t in range(r["frames"] - 1)]
        self._cache: OrderedDict[int, dict] = OrderedDict()  # episode index -> decoded, LRU order
        self.cache_episodes = cache_episodes

    def __len__(self) -> int:
        return len(self.index)

    def episode(self, i: int) -> dict:
        if i in self._cache:
            self._cache.move_to_end(i)
            return self._cache[i]
        ep = load_episode(self.data_dir / self.rows[i]["path"])
        if self.cache_episodes:
            self._cache[i] = ep
            if len(self._cache) > self.cache_episodes:
                self._cache.popitem(last=False)
        return ep

    def __getitem__(self, k: int) -> dict:
        import torch

        i, t = self.index[k]
        ep = self.episode(i)
        T = len(ep["base_pose"])
        obs = np.clip(t - self.obs_stride * np.arange(self.n_obs - 1, -1, -1), 0, T - 1)
        fut = t + 1 + np.arange(self.horizon)
        valid = fut < T
        f = np.minimum(fut, T - 1)
        act = se2.relative(ep["base_pose"][t].astype(np.float64), ep["base_pose"][f].astype(np.float64))
        aux = np.concatenate([ep["bbox"][f], ep["map_uv"][f]], -1)
        aux_valid = np.concatenate([np.repeat((ep["bbox_valid"][f] & valid)[:, None], 4, 1),
                                    np.repeat((ep["map_uv_valid"][f] & valid)[:, None], 2, 1)], 1)
        return {
            "frames": torch.from_numpy(ep["frames"][obs]),  # (n_obs, H, W, 3) uint8
            "actions": torch.from_numpy(act.astype(np.float32)),  # (horizon, 3)
            "action_valid": torch.from_numpy(valid),  # (horizon,)
            "aux": torch.from_numpy(aux.astype(np.float32)),  # (horizon, 6)
            "aux_valid": torch.from_numpy(aux_valid),  # (horizon, 6)
            "state": torch.from_numpy(ep["state"][t]),  # (S,)
            "instruction": ep["instruction"],
            "episode": self.rows[i]["id"],
            "t": t,
        }


def _export_one(job) -> Path:
    src, out, eid, canvas_hw, rest_frames = job
    ep = load_episode(src)
    if canvas_hw is not None:
        from uniwam_policy.data import obs_canvas  # the resize the policy applies to env images

        ep["frames"] = np.stack([obs_canvas({"images": {"nav": f}}, "nav", tuple(canvas_hw)) for f in ep["frames"]])
    if rest_frames:
        # The robot stays at the MAP once it arrives: repeat the last frame and labels (the scene
        # is static) so windows near the end supervise the near-zero chunk the stop rule waits
        # for instead of ending in masked padding. The state's body velocity (v, omega; its
        # last two entries on a mobile robot) is zero at rest.
        for k in ("frames", "base_pose", "state", "bbox", "bbox_valid", "map_uv", "map_uv_valid"):
            ep[k] = np.concatenate([ep[k], np.repeat(ep[k][-1:], rest_frames, axis=0)])
        ep["state"][-rest_frames:, -2:] = 0.0
    p = out / f"{eid}.npz"
    tmp = out / f"{eid}.tmp.npz"
    np.savez_compressed(tmp, **{k: (np.array(v) if isinstance(v, str) else v) for k, v in ep.items()})
    tmp.replace(p)
    return p


def export_npz(data_dir, out_dir, ids=None, *, canvas_hw: tuple[int, int] | None = None, rest_frames: int = 0,
               workers: int = 1) -> list[Path]:
    """One ``<id>.npz`` per episode (policy data contract); returns the written paths.

    ``canvas_hw`` (H, W) stores frames at the policy's canvas (the resize ``obs_canvas`` applies
    to the env's images at inference), ``rest_frames`` appends that many frames of rest at the
    MAP, ``workers`` exports in that many processes. Files are written atomically.
    """
    if not isinstance(rest_frames, int) or rest_frames < 0:
        raise ValueError(f"rest_frames must be an int >= 0; got {rest_frames!r}")
    if not isinstance(workers, int) or workers < 1:  # before anything is made
        raise ValueError(f"workers must be an int >= 1; got {workers!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows = _manifest(data_dir)
    if ids is not None:
        want = set(ids)
        rows = [r for r in rows if r["id"] in want]
    jobs = [(Path(data_dir) / r["path"], out, r["id"], canvas_hw, rest_frames) for r in sorted(rows, key=lambda r: r["id"])]
    return process_map(_export_one, jobs, workers, chunksize=4)
