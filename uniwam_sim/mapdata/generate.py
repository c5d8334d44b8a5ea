"""The MAP-Data episode engine: scenes -> S1 -> S2 -> S3 -> executed, rendered, labelled MCAPs.

Work is split by scene. For scene ``s`` a worker builds the scene (seed from ``(seed, s)``),
compiles it with the robot (:class:`~uniwam_sim.mapdata.labels.SceneSim`), curates its targets
(S1, rejections written to ``curation/<scene>.json``), picks ``targets_per_scene`` of the kept
ones, and for target ``j`` samples observation poses and trajectories (S2, S3) until
``episodes_per_target`` candidates pass every test, the tracking test in one batch
(:mod:`.feasibility`). Each accepted episode ``k`` is then executed through the env's base
controller at 15 Hz (chunks of 16 pose increments re-anchored at the measured pose) and
recorded.

Determinism: every random draw comes from a generator seeded by ``(seed, s)``, ``(seed, s, j)``,
so an episode's content does not depend on the worker count, the order, or which episodes a
resumed run skips. MCAP timestamps are tick counts (``t = frame / 15 s``) and the file carries no
wall-clock or host metadata, so the same arguments give byte-identical files.

Files under ``OUT``::

    config.json                   the generation arguments (a rerun must match them)
    manifest.jsonl                one row per finished episode (see MANIFEST_KEYS), sorted by id
                                  when the run completes
    episodes/<scene>/<id>.mcap    one episode
    curation/<scene>.json         S1 rejections with reasons, kept targets with MAPs, S3 counts

Crash safety: an episode is written to ``<id>.mcap.tmp`` and renamed when complete; its manifest
row is appended (flushed, fsynced) after the rename. A rerun deletes ``*.tmp``, keeps the rows
whose file exists with the recorded sha256, and regenerates everything else (same bytes).

MCAP topics of an episode (JSON unless noted)::

    /camera/<role>/image  foxglove.CompressedImage (JPEG), one per frame and camera role
    /episode              t=0: ids, MAP, front edge, start pose, 5 instructions, intrinsics
    /labels               per frame: base_pose, state, map_uv (eq. map-image-projection),
                          bbox (instance segmentation), valid flags, quality flags, ids
    /action               per frame t < T-1: executed planar increment (dx, dy, dtheta) from
                          frame t to t+1 in the base frame at t, and the reference increment
    /episode/summary      last frame: final pose, errors to the MAP, tolerance flag
"""

from __future__ import annotations

import ctypes
import dataclasses
import json
import multiprocessing as mp
import os
import queue as _queue
import signal
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import se2
from ..errors import UniwamError
from ..fileio import sha256_file, to_plain, write_text_atomic
from ..metrics import range_of
from ..recording import EpisodeWriter
from .curation import CurationConfig, curate
from .feasibility import DEFAULT_BACKEND, EXEC_CHUNK, PlanarBase, check_tracking
from .labels import SceneSim
from .poses import PoseSampling, iter_observation_poses
from .scenes import procedural_scene
from .trajectories import TrajectoryLimits, geodesic_field, plan_and_check

__all__ = ["GenConfig", "MANIFEST_KEYS", "PRESETS", "episode_id", "generate", "load_manifest", "sha256_file"]

MANIFEST_KEYS = ("id", "path", "sha256", "scene", "target", "category", "frames", "initial_pose", "final_pose",
                 "map", "instructions")
CONTROL_HZ = 15.0
FORMAT_VERSION = "1"


@dataclass(frozen=True)
class GenConfig:
    """Generation arguments. Image size is (width, height) in pixels."""

    scenes: int = 4
    targets_per_scene: int = 3
    episodes_per_target: int = 4
    seed: int = 0
    embodiment: str = "cobot_magic"
    image_size: tuple[int, int] = (384, 320)
    cameras: tuple[str, ...] = ("nav",)
    render_quality: str = "fast"
    jpeg_quality: int = 90
    feasibility: str = DEFAULT_BACKEND
    n_rooms: int | None = None
    candidate_factor: int = 3  # observation poses planned per wanted episode, per round (at most)
    rounds: int = 3
    scene_files: tuple[str, ...] = ()  # importer JSONs; when given, scene s is scene_files[s]
    limits: TrajectoryLimits = field(default_factory=TrajectoryLimits)
    curation: CurationConfig = field(default_factory=CurationConfig)
    sampling: PoseSampling = field(default_factory=PoseSampling)

    def __post_init__(self):
        for name in ("scenes", "targets_per_scene", "episodes_per_target", "candidate_factor", "rounds"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an int >= 1; got {v!r}")
        if self.scene_files and self.scenes > len(self.scene_files):
            raise ValueError(f"scenes={self.scenes} but only {len(self.scene_files)} scene files given")
        w, h = self.image_size
        if w < 16 or h < 16:
            raise ValueError(f"image_size must be at least 16x16; got {self.image_size}")

    def to_json(self) -> dict:
        return json.loads(json.dumps(dataclasses.asdict(self)))


PRESETS = {
    "default": GenConfig(),
    # Tests: tiny images, one room, two episodes.
    "debug": GenConfig(scenes=1, targets_per_scene=1, episodes_per_target=2, image_size=(96, 80), n_rooms=1,
                       candidate_factor=2, rounds=2),
}


def episode_id(seed: int, scene: int, target: int, episode: int) -> str:
    return f"s{seed}-{scene:05d}-{target:02d}-{episode:03d}"


def _rng(*keys) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(k) for k in keys]))


def make_scene(cfg: GenConfig, s: int):
    from .. import embodiments

    radius = embodiments.load(cfg.embodiment).base.radius
    if cfg.scene_files:
        from .importer import import_scene

        return import_scene(cfg.scene_files[s], robot_radius=radius)
    seed = int(np.random.SeedSequence([cfg.seed, s, 0x5CE]).generate_state(1)[0])
    return procedural_scene(seed, robot_radius=radius, n_rooms=cfg.n_rooms)


# ----------------------------------------------------------------------------- planning (S1-S3)
@dataclass
class EpisodePlan:
    target_index: int
    episode_index: int
    curated: object
    obs: object
    ref: np.ndarray
    predicted_end: np.ndarray


def plan_scene(cfg: GenConfig, s: int, scene, sim, planar: PlanarBase):
    """(episode plans, curation report) of scene ``s``; deterministic."""
    kept, rejected = curate(scene, sim, cfg.curation)
    order = _rng(cfg.seed, s, 1).permutation(len(kept))
    chosen = [kept[i] for i in order[: cfg.targets_per_scene]]
    plans, per_target = [], []
    feas_s = 0.0
    K = cfg.episodes_per_target
    for j, ct in enumerate(chosen):
        rng = _rng(cfg.seed, s, j, 2)
        geo = geodesic_field(scene.nav_mask, scene.resolution, scene.origin, ct.map[:2])
        counts: Counter = Counter()
        accepted = []
        # Observation poses are drawn lazily and planned one by one until enough pass the S3
        # path tests (one spare), then the tracking check runs on that batch; repeated while
        # short of K and draws remain. Deterministic: draws and their order never depend on
        # timing or on which episodes already exist.
        poses = iter_observation_poses(scene, sim, ct.target, ct.map, ct.front, rng, cfg.sampling,
                                       max_draws=K * cfg.candidate_factor * cfg.rounds * cfg.sampling.attempts)
        budget = K * cfg.candidate_factor * cfg.rounds  # observation poses planned at most
        exhausted = False
        while len(accepted) < K and not exhausted and counts["observation_poses"] < budget:
            passing = []
            need = K - len(accepted) + 1
            while len(passing) < need and counts["observation_poses"] < budget:
                o = next(poses, None)
                if o is None:
                    exhausted = True
                    break
                counts["observation_poses"] += 1
                _, ref, reasons = plan_and_check(scene, o.pose, ct.map, ct.front, sim.hfov, geo, cfg.limits)
                if reasons:
                    counts.update(f"rejected:{r}" for r in reasons[:1])
                else:
                    passing.append((o, ref))
            if passing:
                tf = time.perf_counter()
                res = check_tracking([r for _, r in passing], planar, cfg.feasibility)
                feas_s += time.perf_counter() - tf
                ok = res.ok(cfg.limits.pos_tol_m, cfg.limits.head_tol_rad)
                counts["rejected:end_tolerance"] += int((~ok).sum())
                accepted += [(o, r, res.final_pose[i]) for i, (o, r) in enumerate(passing) if ok[i]]
        for k, (o, ref, end) in enumerate(accepted[:K]):
            plans.append(EpisodePlan(j, k, ct, o, ref, end))
        counts["accepted"] = min(K, len(accepted))
        per_target.append({"index": j, "target": ct.target.name, "category": ct.target.category,
                           "map": list(ct.map), "front": [ct.front[0].tolist(), ct.front[1].tolist()],
                           "trajectories": dict(sorted(counts.items()))})
    report = {"scene": scene.scene_id, "source": scene.source, "rejections": rejected,
              "kept": [{"target": c.target.name, "category": c.target.category, "map": list(c.map)} for c in kept],
              "chosen": per_target, "feasibility_s": feas_s}
    return plans, report


# ----------------------------------------------------------------------------- execution + recording
def instructions(target) -> list[str]:
    from uniwam_tasks.map_nav import instructions_for

    out = instructions_for(target.category, target.color)
    twice = f"{target.color} {target.color} "  # "black black side cabinet"
    return [t.replace(twice, f"{target.color} ") for t in out]


def record_episode(cfg: GenConfig, s: int, scene, sim: SceneSim, plan: EpisodePlan, out: Path, timers=None) -> dict:
    """Execute one plan through the base controller, render and label every tick, write the MCAP;
    returns its manifest row."""
    timers = timers if timers is not None else Counter()
    env = sim.env
    ct, ref = plan.curated, plan.ref
    tgt = ct.target
    eid = episode_id(cfg.seed, s, plan.target_index, plan.episode_index)
    rel_path = Path("episodes") / scene.scene_id / f"{eid}.mcap"
    path = out / rel_path
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(str(path) + ".tmp")
    if tmp.exists():
        tmp.unlink()
    instr = instructions(tgt)
    k_instr = int(_rng(cfg.seed, s, plan.target_index, plan.episode_index, 3).integers(len(instr)))
    n_ticks = len(ref) - 1
    mp_pose = np.asarray(ct.map, float)
    ep = sim.episode_dict(ref[0], mp_pose, tgt.name, ref, instr, max_ticks=n_ticks)
    t0 = time.perf_counter()
    sim.reset_episode(ep)
    timers["render"] += time.perf_counter() - t0
    dt_ns = 1e9 / CONTROL_HZ
    roles = sim.env.roles
    K_nav, _ = sim.camera("nav")
    start = env.base_pose.copy()
    meta = {"id": eid, "scene": scene.scene_id, "scene_index": s, "target": tgt.name, "target_index": plan.target_index,
            "episode_index": plan.episode_index, "category": tgt.category, "color": tgt.color, "room": tgt.room,
            "map": mp_pose, "front": {"midpoint": ct.front[0], "normal": ct.front[1]}, "initial_pose": start,
            "instructions": instr, "instruction_index": k_instr, "range": plan.obs.range,
            "start_distance": float(np.hypot(*(start[:2] - mp_pose[:2]))), "control_hz": CONTROL_HZ,
            "embodiment": cfg.embodiment, "seed": cfg.seed, "image_size": list(sim.env.image_size),
            "cameras": list(roles), "intrinsics": {"nav": K_nav}, "camera_convention": "opencv",
            "reference": ref}
    header = {"format": FORMAT_VERSION, "generator": "uniwam_sim.mapdata", "id": eid}
    state = {"frame": 0, "prev_pose": None}
    with EpisodeWriter(path, metadata=header, jpeg_quality=cfg.jpeg_quality) as w:
        w.json("/episode", 0, meta)

        def record(env_) -> None:
            f = state["frame"]
            t_ns = int(round(f * dt_ns))
            pose = env_.base_pose
            ta = time.perf_counter()
            images = env_.render_images()
            seg = sim.segmentation("nav")
            tb = time.perf_counter()
            timers["render"] += tb - ta
            lab = sim.labels(tgt.name, mp_pose, seg)
            if state["prev_pose"] is not None:
                prev = state["prev_pose"]
                w.json("/action", int(round((f - 1) * dt_ns)),
                       {"frame": f - 1, "nav": se2.relative(prev, pose), "reference": se2.relative(ref[f - 1], ref[f])})
            for role in roles:
                w.image(role, t_ns, images[role])
            lab.update({"frame": f, "base_pose": pose, "state": env_._state(), "scene": scene.scene_id,
                        "target": tgt.name})
            lab["quality"]["tracking_error_m"] = float(np.hypot(*(pose[:2] - ref[min(f, n_ticks), :2])))
            w.json("/labels", t_ns, lab)
            tc = time.perf_counter()
            timers["encode_write"] += tc - tb
            timers["hook"] += tc - ta
            state["frame"] = f + 1
            state["prev_pose"] = pose

        record(env)
        env.tick_hooks = [record]
        hook0 = timers["hook"]
        t1 = time.perf_counter()
        try:
            for k0 in range(0, n_ticks, EXEC_CHUNK):
                chunk = se2.relative(env.base_pose, ref[k0 + 1: k0 + 1 + EXEC_CHUNK])
                env.step({"nav": chunk})
        finally:
            env.tick_hooks = []
        # env.step = physics (16 mj_step per tick, controller) + the per-tick hook + one
        # observation render per chunk; physics here is everything but the hook.
        timers["physics"] += time.perf_counter() - t1 - (timers["hook"] - hook0)
        final = env.base_pose
        pos_err = float(np.hypot(*(final[:2] - mp_pose[:2])))
        head_err = float(abs(se2.wrap_angle(final[2] - mp_pose[2])))
        ok = pos_err <= cfg.limits.pos_tol_m and head_err <= cfg.limits.head_tol_rad
        quality = {"final_pos_error_m": pos_err, "final_head_error_rad": head_err, "within_tolerance": ok,
                   "predicted_final_pose": plan.predicted_end}
        w.json("/episode/summary", int(round((state["frame"] - 1) * dt_ns)),
               {"final_pose": final, "frames": state["frame"], "quality": quality})
    frames = state["frame"]
    return json.loads(json.dumps({
        "id": eid, "path": rel_path.as_posix(), "sha256": sha256_file(path), "scene": scene.scene_id,
        "target": tgt.name, "category": tgt.category, "frames": frames, "initial_pose": start.tolist(),
        "final_pose": final.tolist(), "map": mp_pose.tolist(), "instructions": instr,
        "instruction_index": k_instr, "range": range_of(meta["start_distance"]), "start_distance": meta["start_distance"],
        "scene_index": s, "target_index": plan.target_index, "episode_index": plan.episode_index, "seed": cfg.seed,
        "quality": {"final_pos_error_m": pos_err, "final_head_error_rad": head_err, "within_tolerance": ok},
    }))


_PLANAR: dict[tuple, PlanarBase] = {}


def run_scene(cfg: GenConfig, s: int, done: set, out: Path, emit, timers=None) -> Counter:
    """Generate the missing episodes of scene ``s``; ``emit(row)`` is called per finished one."""
    timers = timers if timers is not None else Counter()
    t0 = time.perf_counter()
    scene = make_scene(cfg, s)
    sim = SceneSim(scene, cfg.embodiment, image_size=cfg.image_size, cameras=cfg.cameras,
                   render_quality=cfg.render_quality)
    timers["scene_build"] += time.perf_counter() - t0
    t0 = time.perf_counter()
    key = (cfg.embodiment, sim.env.substeps)
    if key not in _PLANAR:
        _PLANAR[key] = PlanarBase(cfg.embodiment, sim.env.control_dt, sim.env.substeps)
    try:
        r0 = sim.render_s
        plans, report = plan_scene(cfg, s, scene, sim, _PLANAR[key])
        timers["plan"] += time.perf_counter() - t0
        timers["plan_render"] += sim.render_s - r0  # S1 visibility and S2 pose-visibility renders
        timers["feasibility_s"] += report.pop("feasibility_s", 0.0)
        cur = out / "curation"
        cur.mkdir(parents=True, exist_ok=True)
        write_text_atomic(cur / f"{scene.scene_id}.json", json.dumps(to_plain(report), indent=1, sort_keys=True))
        for plan in plans:
            eid = episode_id(cfg.seed, s, plan.target_index, plan.episode_index)
            if eid in done:
                continue
            t1 = time.perf_counter()
            row = record_episode(cfg, s, scene, sim, plan, out, timers)
            timers["episode_total"] += time.perf_counter() - t1
            timers["episodes"] += 1
            timers["frames"] += row["frames"]
            emit(row)
    finally:
        sim.close()
    return timers


# ----------------------------------------------------------------------------- manifest / resume
def load_manifest(out, *, verify: bool = True) -> dict[str, dict]:
    """Valid rows of ``out/manifest.jsonl`` by id: parseable, file present, sha256 matching
    (``verify``). A torn last line, a duplicate, or a row whose file is missing or differs is
    dropped."""
    out = Path(out)
    rows: dict[str, dict] = {}
    p = out / "manifest.jsonl"
    if not p.exists():
        return rows
    for line in p.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if not isinstance(row, dict) or any(k not in row for k in MANIFEST_KEYS):
            continue
        f = out / row["path"]
        if verify and (not f.is_file() or sha256_file(f) != row["sha256"]):
            continue
        rows[row["id"]] = row
    return rows


def _write_manifest(out: Path, rows) -> None:
    text = "".join(json.dumps(r, sort_keys=True) + "\n" for r in sorted(rows, key=lambda r: r["id"]))
    write_text_atomic(out / "manifest.jsonl", text)


def _check_config(out: Path, cfg: GenConfig) -> None:
    p = out / "config.json"
    want = json.dumps(cfg.to_json(), indent=1, sort_keys=True)
    if p.exists():
        have = p.read_text()
        if have != want:
            raise UniwamError(f"{out} was generated with other arguments ({p}); rerun with the same arguments "
                              "to resume, or use a new --out")
        return
    write_text_atomic(p, want)


# ----------------------------------------------------------------------------- workers
_QUEUE = None


def _init_worker(q) -> None:
    global _QUEUE
    _QUEUE = q
    try:  # die with the parent (SIGKILL included): no orphan keeps writing
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)
    except (OSError, AttributeError):
        pass
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("LP_NUM_THREADS", "1")  # one llvmpipe render thread per worker process


def _scene_task(cfg: GenConfig, s: int, done: set, out: str) -> dict:
    timers = run_scene(cfg, s, done, Path(out), lambda row: _QUEUE.put(("row", row)))
    return dict(timers)


def _ray_generate(cfg, address, todo, done, out, emit):
    try:
        import ray
    except ImportError:
        raise UniwamError("--ray needs Ray: pip install 'uniwam-sim[ray]' (or 'ray>=2.9'), or leave --ray out "
                          "to use local processes") from None
    ray.init(address=address)
    remote = ray.remote(lambda c, s, d, o: _collect_scene(c, s, d, o))
    pending = [remote.remote(cfg, s, done, str(out)) for s in todo]
    timers = Counter()
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        rows, t = ray.get(ready[0])
        for row in rows:
            emit(row)
        timers.update(t)
    return timers


def _collect_scene(cfg, s, done, out):
    rows = []
    t = run_scene(cfg, s, done, Path(out), rows.append)
    return rows, dict(t)


def generate(cfg: GenConfig, out_dir, *, workers: int = 1, progress: bool = True, ray_address: str | None = None) -> dict:
    """Generate (or resume) the dataset in ``out_dir``; returns a summary with timers."""
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an int >= 1; got {workers!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _check_config(out, cfg)
    for tmp in out.rglob("*.tmp"):  # partials of a killed run
        tmp.unlink()
    done = load_manifest(out)
    _write_manifest(out, done.values())
    resumed = len(done)
    expected = cfg.scenes * cfg.targets_per_scene * cfg.episodes_per_target
    from tqdm import tqdm

    bar = tqdm(total=expected, initial=min(resumed, expected), unit="ep", desc="mapdata", disable=not progress,
               dynamic_ncols=True)
    mf = open(out / "manifest.jsonl", "a")
    t_start = time.perf_counter()
    timers: Counter = Counter()

    def emit(row):
        mf.write(json.dumps(row, sort_keys=True) + "\n")
        mf.flush()
        os.fsync(mf.fileno())
        done[row["id"]] = row
        bar.update(1)

    done_ids = set(done)
    try:
        if ray_address:
            timers.update(_ray_generate(cfg, ray_address, range(cfg.scenes), done_ids, out, emit))
        elif workers == 1:
            for s in range(cfg.scenes):
                run_scene(cfg, s, done_ids, out, emit, timers)
        else:
            ctx = mp.get_context("spawn")
            q = ctx.Queue()
            with ctx.Pool(min(workers, cfg.scenes), initializer=_init_worker, initargs=(q,)) as pool:
                results = [pool.apply_async(_scene_task, (cfg, s, done_ids, str(out))) for s in range(cfg.scenes)]
                while True:
                    try:
                        kind, row = q.get(timeout=0.2)
                        emit(row)
                        continue
                    except _queue.Empty:
                        pass
                    for r in results:
                        if r.ready() and not r.successful():
                            r.get()  # re-raise the worker's error
                    if all(r.ready() for r in results):
                        while True:  # drain
                            try:
                                emit(q.get(timeout=0.5)[1])
                            except _queue.Empty:
                                break
                        break
                for r in results:
                    timers.update(r.get())
    finally:
        mf.close()
        bar.close()
    _write_manifest(out, done.values())
    wall = time.perf_counter() - t_start
    return {"episodes": len(done), "new": len(done) - resumed, "resumed": resumed, "expected": expected,
            "wall_s": wall, "workers": workers, "timers": {k: (round(v, 4) if isinstance(v, float) else v)
                                                          for k, v in timers.items()}}
