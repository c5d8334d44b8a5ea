"""End-effector image-track labels, report Alg. 1-3 (``uniwam-sim label-eef --data DIR``).

Alg. 1 (calibrated geometry, :func:`calibrated_geometry`): per tick and arm, the flange (J6,
offset ``o_j6`` = 0) and a visible-gripper point (offset ``o_vis`` along the flange z axis: the
hand between the finger roots) are mapped arm base -> reference (``T_ref_base`` of the calibration
registry) -> main camera (the recorded per-step ``T_ref_cam``), projected with the pinhole
``K``; geometric validity = z > ``z_min`` and inside the image and inside the operation mask.

Alg. 2 (visibility, :func:`visibility`): a pluggable appearance scorer scores the gripper point
every ``stride``-th frame (:class:`SegmentationScorer`, the default in simulation, reads the
recorded gripper segmentation; :class:`DinoPrototypeScorer` needs user-supplied weights on disk).
Scores are interpolated within contiguous valid segments only, thresholded with hysteresis
(``eta_in`` > ``eta_out``), gated by validity, then gaps shorter than ``n_gap`` are filled and runs
shorter than ``n_run`` removed. Quality codes: 1 visible, 2 valid but occluded, 0 invalid.

Alg. 3 (:func:`label_dataset`): all episodes in parallel, the calibration resolved from the
registry and checked against the digest recorded in the episode, ``<id>.labels.npz`` and a
``<id>.labels_report.json`` (with the labelled MCAP's sha256 and the labels file's own) beside each
episode, then a final check that every manifest episode has complete labels of its current
recording. Both files are written atomically, the report last: a run killed between the two
leaves labels whose sha256 is not the report's, which the check rejects.
"""

from __future__ import annotations

import io
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from .. import geometry as geo
from ..calibration import Calibration, calibration
from ..errors import UniwamError
from ..fileio import sha256_file, write_bytes_atomic, write_text_atomic

__all__ = [
    "DinoPrototypeScorer", "LabelError", "LabelParams", "SegmentationScorer", "calibrated_geometry", "fill_gaps",
    "hysteresis", "interpolate_valid", "label_dataset", "label_episode", "remove_short_runs", "validate_calibration",
    "visibility",
]


class LabelError(UniwamError, ValueError):
    """Bad calibration, incomplete labels or malformed episodes."""


@dataclass(frozen=True)
class LabelParams:
    vis_fraction: float = 0.5  # o_vis = vis_fraction * (flange -> TCP) offset: on the hand, between the finger roots
    z_min: float = 0.05  # [m]
    stride: int = 1  # score every k-th frame
    eta_in: float = 0.3
    eta_out: float = 0.1
    n_gap: int = 3  # fill invisible gaps shorter than this [frames]
    n_run: int = 3  # drop visible runs shorter than this [frames]
    window_px: int = 2  # segmentation scorer: half window around the point

    def __post_init__(self):
        if not self.eta_in > self.eta_out:
            raise LabelError(f"hysteresis needs eta_in > eta_out; got {self.eta_in=} {self.eta_out=}")
        if self.stride < 1 or self.n_gap < 0 or self.n_run < 0:
            raise LabelError(f"stride >= 1, n_gap >= 0, n_run >= 0 required; got {self.stride=} {self.n_gap=} {self.n_run=}")


# ---------------------------------------------------------------------------------------- Alg. 1
def validate_calibration(cal: Calibration, recorded_digest: str | None = None) -> dict:
    """Check K and the extrinsics; return the provenance record (hash included)."""
    cam = cal.camera(cal.main_role)
    K = cam.K_array()
    if not (np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0 and K[2, 2] == 1):
        raise LabelError(f"calibration {cal.embodiment}: bad intrinsics K={K.tolist()}")
    for arm, _ in cal.T_ref_base:
        R = cal.T_ref_base_array(arm)[:3, :3]
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6):
            raise LabelError(f"calibration {cal.embodiment}: T_ref_base of arm {arm!r} is not a rigid transform")
    digest = cal.digest()
    if recorded_digest is not None and recorded_digest != digest:
        raise LabelError(f"calibration digest {digest} differs from the one recorded with the episode ({recorded_digest}); "
                         "the episode was recorded with another calibration")
    return {"embodiment": cal.embodiment, "digest": digest, "main_role": cal.main_role, "camera": cam.name,
            "width": cam.width, "height": cam.height, "K": K.tolist(), "source": "uniwam_sim.calibration registry"}


def calibrated_geometry(ticks: list[dict], cal: Calibration, params: LabelParams, o_vis: list[np.ndarray],
                        op_mask: np.ndarray | None = None) -> dict:
    """Alg. 1. Returns ``uv_j6``, ``uv_vis`` (T, A, 2) pixels, ``p_vis`` (T, A, 3) camera frame,
    ``valid`` (T, A) bool."""
    cam = cal.camera(cal.main_role)
    K, W, H = cam.K_array(), cam.width, cam.height
    arms = [a for a, _ in cal.T_ref_base]
    T, A = len(ticks), len(arms)
    uv_j6, uv_vis = np.zeros((T, A, 2)), np.zeros((T, A, 2))
    p_vis = np.zeros((T, A, 3))
    valid = np.zeros((T, A), bool)
    for t, tk in enumerate(ticks):
        T_cam_ref = geo.invert(np.asarray(tk["T_ref_cam"]))
        for i, arm in enumerate(arms):
            T_cb = T_cam_ref @ cal.T_ref_base_array(arm) @ np.asarray(tk["arms"][i]["T_base_flange"])
            pts = geo.transform_points(T_cb, np.array([np.zeros(3), o_vis[i]]))  # (2, 3): J6, vis
            uv = geo.project(K, pts)
            uv_j6[t, i], uv_vis[t, i], p_vis[t, i] = uv[0], uv[1], pts[1]
            ok = pts[1, 2] > params.z_min and bool(geo.in_image(uv[1], W, H))
            if ok and op_mask is not None:
                ok = bool(op_mask[int(round(uv[1, 1])), int(round(uv[1, 0]))])
            valid[t, i] = ok
    return {"uv_j6": uv_j6, "uv_vis": uv_vis, "p_vis": p_vis, "valid": valid}


# ---------------------------------------------------------------------------------------- Alg. 2
class SegmentationScorer:
    """Score = fraction of arm ``i``'s gripper pixels in a (2w+1)^2 window at the point
    (rendered segmentation: the point's true visibility in simulation)."""

    name = "segmentation"

    def __init__(self, window_px: int = 2):
        self.w = int(window_px)

    def __call__(self, episode: dict, uv: np.ndarray, frames: np.ndarray) -> np.ndarray:
        seg = episode["seg"]
        out = np.full((len(frames), uv.shape[1]), np.nan)
        H, W = seg.shape[1:3]
        for k, t in enumerate(frames):
            for i in range(uv.shape[1]):
                u, v = uv[t, i]
                if not (np.isfinite(u) and np.isfinite(v)):
                    continue
                c, r = int(round(u)), int(round(v))
                r0, r1, c0, c1 = max(0, r - self.w), min(H, r + self.w + 1), max(0, c - self.w), min(W, c + self.w + 1)
                patch = seg[t, r0:r1, c0:c1]
                out[k, i] = float((patch == i + 1).mean()) if patch.size else 0.0
        return out


class DinoPrototypeScorer:
    """DINOv2 patch-token score: max cosine to positive EEF prototypes minus max cosine to negative
    background prototypes (report Alg. 2). Needs a TorchScript DINOv2 backbone (``weights``,
    returning (B, N, D) patch tokens for 224x224 input, patch 14) and ``prototypes`` (npz with
    ``pos`` (P, D), ``neg`` (Q, D)) on disk; nothing is downloaded."""

    name = "dinov2"

    def __init__(self, weights: str, prototypes: str, device: str = "cpu"):
        for p in (weights, prototypes):
            if not Path(p).exists():
                raise LabelError(f"DINOv2 scorer needs files on disk; {p!r} does not exist (no downloads are made)")
        import torch

        self.torch = torch
        self.model = torch.jit.load(weights, map_location=device).eval()
        pr = np.load(prototypes)
        self.pos = torch.nn.functional.normalize(torch.as_tensor(pr["pos"], dtype=torch.float32), dim=-1)
        self.neg = torch.nn.functional.normalize(torch.as_tensor(pr["neg"], dtype=torch.float32), dim=-1)
        self.device = device

    def __call__(self, episode: dict, uv: np.ndarray, frames: np.ndarray) -> np.ndarray:
        torch = self.torch
        imgs = episode["frames"]
        H, W = imgs.shape[1:3]
        out = np.full((len(frames), uv.shape[1]), np.nan)
        mean, std = np.array([0.485, 0.456, 0.406]), np.array([0.229, 0.224, 0.225])
        with torch.no_grad():
            for k, t in enumerate(frames):
                x = cv2.resize(imgs[t], (224, 224)).astype(np.float32) / 255.0
                x = torch.as_tensor(((x - mean) / std).transpose(2, 0, 1)[None], dtype=torch.float32, device=self.device)
                tok = torch.nn.functional.normalize(self.model(x)[0], dim=-1)  # (256, D)
                for i in range(uv.shape[1]):
                    u, v = uv[t, i]
                    if not (np.isfinite(u) and np.isfinite(v)):  # behind the camera: no score
                        continue
                    c, r = int(np.clip(u / W * 16, 0, 15)), int(np.clip(v / H * 16, 0, 15))
                    f = tok[r * 16 + c]
                    out[k, i] = float((self.pos @ f).max() - (self.neg @ f).max())
        return out


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) runs of True."""
    m = np.concatenate([[False], mask.astype(bool), [False]])
    d = np.diff(m.astype(int))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True))


def interpolate_valid(frames: np.ndarray, scores: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Per-frame scores from the scored ``frames``, interpolated only inside contiguous valid
    segments (no interpolation across invalid frames); NaN outside."""
    T = len(valid)
    out = np.full(T, np.nan)
    for s, e in _runs(valid):
        sel = (frames >= s) & (frames < e) & np.isfinite(scores)
        if not sel.any():
            continue
        out[s:e] = np.interp(np.arange(s, e), frames[sel], scores[sel])
    return out


def hysteresis(score: np.ndarray, eta_in: float, eta_out: float) -> np.ndarray:
    """On when the score rises above ``eta_in``, off when it falls below ``eta_out``; NaN -> off."""
    if not eta_in > eta_out:
        raise LabelError(f"hysteresis needs eta_in > eta_out; got {eta_in=} {eta_out=}")
    z = np.zeros(len(score), bool)
    on = False
    for t, s in enumerate(score):
        if not np.isfinite(s):
            on = False
        elif on and s < eta_out:
            on = False
        elif not on and s > eta_in:
            on = True
        z[t] = on
    return z


def fill_gaps(z: np.ndarray, n_gap: int, allowed: np.ndarray | None = None) -> np.ndarray:
    """Set interior off-gaps shorter than ``n_gap`` (between two on-runs) to on, where allowed."""
    z = z.copy()
    for s, e in _runs(~z):
        if s > 0 and e < len(z) and e - s < n_gap and (allowed is None or allowed[s:e].all()):
            z[s:e] = True
    return z


def remove_short_runs(z: np.ndarray, n_run: int) -> np.ndarray:
    z = z.copy()
    for s, e in _runs(z):
        if e - s < n_run:
            z[s:e] = False
    return z


def visibility(episode: dict, uv: np.ndarray, valid: np.ndarray, scorer, params: LabelParams) -> dict:
    """Alg. 2: returns ``z`` (T, A) visibility, ``score`` (T, A), ``quality`` (T, A) uint8."""
    T, A = valid.shape
    frames = np.arange(0, T, params.stride)
    raw = scorer(episode, uv, frames)  # (len(frames), A)
    z = np.zeros((T, A), bool)
    score = np.full((T, A), np.nan)
    for i in range(A):
        s = interpolate_valid(frames, raw[:, i], valid[:, i])
        score[:, i] = s
        zi = hysteresis(s, params.eta_in, params.eta_out) & valid[:, i]
        zi = fill_gaps(zi, params.n_gap, allowed=valid[:, i])
        z[:, i] = remove_short_runs(zi, params.n_run)
    q = np.where(z, 1, np.where(valid, 2, 0)).astype(np.uint8)
    return {"z": z, "score": score, "quality": q}


# ---------------------------------------------------------------------------------------- Alg. 3
def _load(path: Path) -> dict:
    """Meta, ticks, main-camera frames and gripper segmentation of one episode (the other
    cameras' images are left encoded: labels need the main view only)."""
    from ..recording import _decode_image, read_episode

    rec = read_episode(path, decode_images=False)
    tp = rec["topics"]
    meta = tp["/episode"][0][1]
    role = meta["main_role"]
    ticks = [m for _, m in tp["/tick"]]
    frames = np.stack([_decode_image(m) for _, m in tp[f"/camera/{role}/image"]])
    seg_msgs = tp.get("/camera/main_seg/image")
    seg = np.stack([_decode_image(m)[..., 0] for _, m in seg_msgs]) if seg_msgs else None
    if len(frames) != len(ticks):
        raise LabelError(f"{path}: {len(frames)} frames but {len(ticks)} ticks")
    return {"meta": meta, "ticks": ticks, "frames": frames, "seg": seg,
            "result": tp["/result"][0][1] if tp.get("/result") else {}}


def _o_vis(ticks, n_arms, frac) -> list[np.ndarray]:
    out = []
    for i in range(n_arms):
        T_bf = np.asarray(ticks[0]["arms"][i]["T_base_flange"])
        T_be = np.asarray(ticks[0]["arms"][i]["T_base_eef"])
        out.append(frac * (geo.invert(T_bf) @ T_be)[:3, 3])  # along the flange frame, fixed
    return out


def label_episode(path, params: LabelParams = LabelParams(), scorer=None, op_mask=None) -> dict:
    """Label one MCAP episode; writes ``<stem>.labels.npz`` and ``<stem>.labels_report.json``."""
    path = Path(path)
    ep = _load(path)
    meta = ep["meta"]
    W, H = meta["image_size"]
    cal = calibration(meta["embodiment"], resolution=(W, H))
    prov = validate_calibration(cal, meta.get("calibration_digest"))
    scorer = scorer or SegmentationScorer(params.window_px)
    if isinstance(scorer, SegmentationScorer) and ep["seg"] is None:
        raise LabelError(f"{path} has no /camera/main_seg/image; record with uniwam-sim demos or pass another scorer")
    A = len(meta["arms"])
    o_vis = _o_vis(ep["ticks"], A, params.vis_fraction)
    g = calibrated_geometry(ep["ticks"], cal, params, o_vis, op_mask)
    v = visibility(ep, g["uv_vis"], g["valid"], scorer, params)
    T = len(ep["ticks"])
    tracks = np.zeros((T, 4), np.float32)
    track_vis = np.zeros((T, 2), np.uint8)
    for i in range(A):
        tracks[:, 2 * i] = g["uv_vis"][:, i, 0] / W
        tracks[:, 2 * i + 1] = g["uv_vis"][:, i, 1] / H
        track_vis[:, i] = v["quality"][:, i]
    stem = path.with_suffix("")
    lab = Path(f"{stem}.labels.npz")
    buf = io.BytesIO()  # a few per-frame arrays: small enough to write in one piece
    np.savez_compressed(buf, uv_j6=g["uv_j6"].astype(np.float32), uv_vis=g["uv_vis"].astype(np.float32),
                        valid=g["valid"], visible=v["z"], score=v["score"].astype(np.float32), quality=v["quality"],
                        tracks=tracks, track_vis=track_vis)
    write_bytes_atomic(lab, buf.getvalue())
    report = {
        "episode": path.name, "episode_sha256": sha256_file(path), "labels_sha256": sha256_file(lab),
        "frames": T, "arms": meta["arms"], "scorer": scorer.name, "params": asdict(params),
        "calibration": prov, "o_vis_flange": [o.tolist() for o in o_vis],
        "per_arm": {arm: {"valid": int(g["valid"][:, i].sum()), "visible": int(v["z"][:, i].sum()),
                          "occluded": int(((v["quality"][:, i]) == 2).sum()), "invalid": int((v["quality"][:, i] == 0).sum())}
                    for i, arm in enumerate(meta["arms"])},
        "complete": True,
    }
    write_text_atomic(f"{stem}.labels_report.json", json.dumps(report, indent=1))  # last: it vouches for the labels
    return report


def _label_one(args):
    path, params = args
    try:
        return str(path), label_episode(path, params), None
    except Exception as e:  # reported per episode; the final check fails the run
        return str(path), None, f"{type(e).__name__}: {e}"


def check_complete(data_dir) -> list[str]:
    """Episodes of the manifest whose labels are missing or inconsistent (empty list: complete)."""
    data_dir = Path(data_dir)
    bad = []
    for line in (data_dir / "manifest.jsonl").read_text().splitlines():
        if not line.strip():
            continue
        row = json.loads(line)
        stem = (data_dir / row["path"]).with_suffix("")
        lab, rep = Path(f"{stem}.labels.npz"), Path(f"{stem}.labels_report.json")
        if not lab.exists() or not rep.exists():
            bad.append(row["id"])
            continue
        r = json.loads(rep.read_text())
        if "sha256" in row and r.get("episode_sha256") != row["sha256"]:  # labels of another recording
            bad.append(row["id"])
            continue
        if r.get("labels_sha256") != sha256_file(lab):  # not the labels this report describes (or a pre-hash report)
            bad.append(row["id"])
            continue
        with np.load(lab) as z:
            if z["quality"].shape[0] != r["frames"] or not r.get("complete"):
                bad.append(row["id"])
    return bad


def label_dataset(data_dir, params: LabelParams = LabelParams(), workers: int = 1, progress: bool = True) -> dict:
    """Alg. 3 over every episode of ``data_dir/manifest.jsonl``; raises if labels end incomplete."""
    from tqdm import tqdm

    data_dir = Path(data_dir)
    mf = data_dir / "manifest.jsonl"
    if not mf.exists():
        raise LabelError(f"no manifest.jsonl in {data_dir}; generate demos first (uniwam-sim demos --out {data_dir})")
    rows = [json.loads(x) for x in mf.read_text().splitlines() if x.strip()]
    jobs = [(data_dir / r["path"], params) for r in rows]
    errors = {}
    bar = tqdm(total=len(jobs), desc="label-eef", disable=not progress)
    if workers > 1 and len(jobs) > 1:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
            for p, _, err in pool.imap_unordered(_label_one, jobs):
                if err:
                    errors[p] = err
                bar.update(1)
    else:
        for job in jobs:
            p, _, err = _label_one(job)
            if err:
                errors[p] = err
            bar.update(1)
    bar.close()
    missing = check_complete(data_dir)
    summary = {"episodes": len(rows), "errors": errors, "incomplete": missing}
    write_text_atomic(data_dir / "labels_summary_report.json", json.dumps(summary, indent=1))
    if errors or missing:
        raise LabelError(f"labels incomplete for {len(missing)} of {len(rows)} episodes; errors: {errors}")
    return summary

