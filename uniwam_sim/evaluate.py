"""Closed-loop evaluation with the report's protocol.

Per episode: reset from a seeded (or recorded) initial configuration, query the policy once per
chunk, apply the near-zero stop rule (three consecutive near-zero chunks end the episode and the
third is not executed; primitive interfaces stop at their stop token: a chunk that opens with
it is not executed, one that holds it later runs its moves before it, then ends), and cap the episode at
twice the reference trajectory's ticks. The reached pose is scored against the reference MAP.

Episode seeds come from ``SeedSequence([seed, index])``, so results do not depend on the number
of workers or their order.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from . import machine, metrics
from .controllers.base import STOP
from .errors import UniwamError
from .fileio import to_plain, write_text_atomic
from .policies import check_policy_mode

__all__ = ["EvalConfig", "episode_seed", "evaluate", "run_episode", "write_results"]


@dataclass(frozen=True)
class EvalConfig:
    task: str = "map-nav"
    embodiment: str = "cobot_magic"
    policy: str = "expert"
    episodes: int = 30
    seed: int = 0
    workers: int = 1
    render_quality: str = "fast"
    execute_steps: int = 16
    video_episodes: tuple[int, ...] = (0,)  # episode indices whose nav camera goes to MP4
    record: bool = False  # one MCAP per episode
    device: str = "cpu"
    # sampler of a checkpoint policy (uniwam_policy.inference.MODES); the CUDA-graph modes cut a
    # GPU policy call's launch overhead (small preset: about 52 -> 8 ms on an H100), which matters
    # when many evaluation workers share one GPU; "compilefull" is the compiled mode for CPUs
    policy_mode: str = "eager"
    ray: str | None = None  # Ray address ("local" starts one here); None: local processes
    env_kwargs: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1; got {self.episodes}")
        if self.workers < 1:
            raise ValueError(f"workers must be >= 1; got {self.workers}")
        check_policy_mode(self.policy, self.policy_mode, self.device)

    @classmethod
    def replay(cls, recorded: dict, **overrides) -> EvalConfig:
        """The config that runs a recorded evaluation's episodes again (``results.json``'s
        ``config``): same task, embodiment, policy, episodes, seed, rendering, execution and env
        arguments, so the same starts; no videos; ``overrides`` (workers, device, policy, ...)
        replace what differs on this run."""
        keep = ("task", "embodiment", "policy", "episodes", "seed", "render_quality",
                "execute_steps", "env_kwargs")
        return cls(**({k: recorded[k] for k in keep} | {"video_episodes": ()} | overrides))


def episode_seed(seed: int, index: int) -> int:
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


def run_episode(env, policy, index: int, seed: int, *, on_tick: Callable | None = None,
                initial_config: dict | None = None) -> dict:
    """One closed-loop episode; returns its record (JSON-serializable)."""
    interface = policy.metadata.get("interface", "pose")
    options = {"initial_config": initial_config} if initial_config else None
    obs, info = env.reset(seed=seed, options=options)
    near_zero, chunks, reason = 0, 0, None
    try:  # a remote policy reconnects here: a server that is down fails this episode only
        policy.reset()
    except (ConnectionError, TimeoutError, OSError) as e:
        reason = f"policy_error: {type(e).__name__}: {e}"
    if on_tick is not None:
        on_tick(env)
    stop_after = False  # primitive interfaces: this chunk holds a stop token after its first code
    aux_trace = []  # the policy's first-step auxiliary predictions per chunk, when it gives any
    t0 = time.perf_counter()
    infer_s = 0.0
    # Manipulation and mobile manipulation follow the report's real-robot protocol: a near-zero
    # base chunk is not executed and the episode ends on success or at the task's tick cap.
    # "Near zero" is the MAP-Bench test (80 % of the poses, the last included): the report's
    # "displacement stays below 0.05 m and 0.05 rad, analogous to the stopping rule" is read as
    # that rule, so a chunk suppressed here is one that would count toward a MAP-Bench stop.
    # MAP navigation follows the MAP-Bench stop rule.
    manip_task = "manip" in getattr(env, "streams", ("nav",))
    while reason is None:
        t = time.perf_counter()
        try:
            action = policy.infer(obs)
        except (ConnectionError, TimeoutError, OSError) as e:
            reason = f"policy_error: {type(e).__name__}: {e}"
            break
        infer_s += time.perf_counter() - t
        if manip_task:
            act = {k: v for k, v in action.items() if k in env.streams}
            if "nav" in act and interface != "primitive" and metrics.is_near_zero(act["nav"], interface, dt=env.control_dt):
                del act["nav"]
            if not act and "nav" in env.streams:
                act = {"nav": np.zeros((1, 2 if interface == "velocity" else 3), np.float32)}
            if not act:
                raise UniwamError(f"policy {policy.metadata.get('name')!r} returned no chunk for {list(env.streams)}")
        else:
            chunk = action.get("nav") if isinstance(action, dict) else None
            if chunk is None:
                raise UniwamError(f"policy {policy.metadata.get('name')!r} returned no 'nav' chunk; keys: {list(action)}")
            if interface == "primitive":
                codes = np.asarray(chunk).ravel()
                if codes.size and codes[0] == STOP:
                    reason = "stop_token"
                    break
                # a stop token later in the chunk: the env runs the moves before it, then the
                # episode ends (the policy has predicted its stop)
                stop_after = bool((codes == STOP).any())
            elif metrics.is_near_zero(chunk, interface, dt=env.control_dt):
                near_zero += 1
                if near_zero == 3:
                    reason = "stop_rule"  # the third near-zero chunk is not executed
                    break
            else:
                near_zero = 0
            act = action
        aux = action.get("aux")
        if isinstance(aux, dict) and aux:
            aux_trace.append({"tick": env.ticks} | {k: np.asarray(v).reshape(len(np.asarray(v)), -1)[0] for k, v in aux.items()})
        obs, _, _, truncated, info = env.step(act)
        chunks += 1
        if manip_task and info.get("success"):
            reason = "success"
            break
        if stop_after:
            reason = "stop_token"
            break
        if truncated:
            reason = "max_steps"
            break
    pose = info["base_pose"]
    # Mobile manipulation scores the base where it stopped for manipulation, when it did.
    pos_err = info.get("e_pos_at_stop") if info.get("e_pos_at_stop") is not None else info.get("pos_error_m")
    head_err = info.get("e_head_at_stop") if info.get("e_head_at_stop") is not None else info.get("head_error_rad")
    return to_plain({
        "index": index,
        "seed": seed,
        "task": env.task.name,
        "target": info.get("target"),
        "category": info.get("category"),
        "instruction": env.episode["instruction"],
        "start_distance_m": info.get("start_distance"),
        "range": info.get("range"),
        "pos_error_m": pos_err,
        "head_error_rad": head_err,
        "E_pos_cm": None if pos_err is None else pos_err * 100.0,
        "E_head_deg": None if head_err is None else math.degrees(head_err),
        "success": info.get("success"),
        "stop_reason": reason,
        "chunks": chunks,
        "steps": info["ticks"],
        "max_steps": info["max_ticks"],
        "final_pose": pose,
        "map": info.get("map"),
        "initial_config": info["initial_config"],
        "trajectory": np.round(np.array(env.trajectory), 4),
        "wall_s": time.perf_counter() - t0,
        "infer_s": infer_s,
        "aux_trace": aux_trace,
    })


# ---------------------------------------------------------------------------- workers
_WORKER: dict = {}


def _make_env(cfg: EvalConfig, policy):
    from .registry import make

    kw = {"observe_images": bool(policy.metadata.get("uses_images", True))} | dict(cfg.env_kwargs)
    return make(cfg.task, cfg.embodiment, seed=cfg.seed, render_quality=cfg.render_quality,
                execute_steps=cfg.execute_steps, nav_interface=policy.metadata.get("interface", "pose"),
                privileged=bool(policy.metadata.get("privileged")), **kw)


def _limit_cpu_threads(cfg: EvalConfig) -> None:
    """One torch thread per worker for a CPU policy, unless the user set OMP_NUM_THREADS.

    Two reasons. Determinism: a float reduction split over another number of threads rounds
    differently, and the closed loop amplifies that (the same tiny map-nav checkpoint, 8 seeded
    episodes, 2 threads against 1: 7 of 8 ended at other poses, up to 2.7 cm apart), so a thread
    count taken from the core count would make the scores depend on the machine and on
    ``workers``. Speed: each worker steps MuJoCo, renders and runs the policy in turn, and more
    threads make OpenMP spin against the renderer and the other workers (UniWAM small, one chunk,
    on a loaded 2-core VM: 8.5 s with 2 threads, 0.55 s with 1). Use more workers for throughput.
    """
    if cfg.device != "cpu" or "OMP_NUM_THREADS" in os.environ or "torch" not in sys.modules:
        return
    import torch

    torch.set_num_threads(cpu_torch_threads(cfg))  # the count the results record


def _gpu(cfg: EvalConfig) -> dict:
    """{"gpu": card name} for a policy on a CUDA device, else {}."""
    if not str(cfg.device).startswith("cuda"):
        return {}
    import torch

    return {"gpu": torch.cuda.get_device_name(torch.device(cfg.device))}


def cpu_torch_threads(cfg: EvalConfig) -> int | None:
    """The torch threads a CPU policy's worker runs (1, or the user's OMP_NUM_THREADS); None on
    a GPU. Recorded with the results, since CPU scores depend on it (see _limit_cpu_threads)."""
    if cfg.device != "cpu":
        return None
    omp = os.environ.get("OMP_NUM_THREADS")
    return 1 if omp is None else (int(omp) if omp.strip().isdigit() else None)


def _worker_init(cfg: EvalConfig) -> None:
    from .policies import resolve  # at call time: tests replace policies.resolve
    from .registry import task_streams

    if cfg.policy == "expert" and cfg.task != "map-nav":
        # The manipulation experts script from the env's state: build the env first.
        from .datagen.demos import make_expert
        from .registry import make

        # they read the env's state, never the cameras: no rendering per chunk
        env = make(cfg.task, cfg.embodiment, seed=cfg.seed, render_quality=cfg.render_quality,
                   execute_steps=cfg.execute_steps, privileged=True,
                   **({"observe_images": False} | dict(cfg.env_kwargs)))
        _WORKER.update(cfg=cfg, policy=make_expert(env), env=env)
        return
    policy = resolve(cfg.policy, task=cfg.task, device=cfg.device, streams=task_streams(cfg.task, cfg.embodiment),
                     mode=cfg.policy_mode)
    _limit_cpu_threads(cfg)
    _WORKER.update(cfg=cfg, policy=policy, env=_make_env(cfg, policy))


def _worker_run(job: tuple[int, str | None, dict | None]) -> dict:
    index, out_dir, init = job
    cfg, env, policy = _WORKER["cfg"], _WORKER["env"], _WORKER["policy"]
    hooks = []
    if out_dir is not None and index in cfg.video_episodes:
        hooks.append(_VideoHook(Path(out_dir) / f"episode_{index:04d}_nav.mp4"))
    if out_dir is not None and cfg.record:
        from .recorder import EpisodeRecorderHook

        hooks.append(EpisodeRecorderHook(Path(out_dir) / "episodes" / f"episode_{index:04d}.mcap", env, policy))
    env.tick_hooks[:] = hooks
    ended = False
    try:
        rec = run_episode(env, policy, index, episode_seed(cfg.seed, index), initial_config=init,
                          on_tick=(lambda e: [h(e) for h in hooks]) if hooks else None)
        ended = True
    finally:
        # an episode that raised is not finalised: its recording stays a .tmp (recording.recover)
        for h in hooks:
            (h.close if ended else getattr(h, "abandon", h.close))()
        env.tick_hooks[:] = []
    return rec


def draw_aux(frame: np.ndarray, aux: dict | None) -> np.ndarray:
    """Overlay a policy's auxiliary navigation predictions on an RGB frame (copy): the target box
    (magenta) and the projected MAP (cyan), as in the report's auxiliary-prediction figure."""
    import cv2

    out = frame.copy()
    if not aux:
        return out
    h, w = out.shape[:2]
    box = aux.get("nav_bbox")
    if box is not None:
        u0, v0, u1, v1 = (np.asarray(box, float).reshape(-1, 4)[0] * [w, h, w, h]).astype(int)
        cv2.rectangle(out, (u0, v0), (u1, v1), (255, 0, 255), 2)
    uv = aux.get("nav_map_uv")
    if uv is not None:
        u, v = (np.asarray(uv, float).reshape(-1, 2)[0] * [w, h]).astype(int)
        cv2.circle(out, (u, v), 6, (0, 255, 255), -1)
    return out


class _VideoHook:
    """Writes the nav camera after every tick to an H.264 MP4 (imageio-ffmpeg's bundled ffmpeg).
    When the policy returns auxiliary predictions, they are drawn on the frames."""

    def __init__(self, path: Path, fps: int = 15):
        self.path, self.fps, self._writer, self._tmp = path, fps, None, path.with_suffix(".tmp.mp4")

    def __call__(self, env) -> None:
        frame = env.renderer.render(env.data, env._cameras.get("nav", next(iter(env._cameras.values()))))
        last = getattr(env, "last_action", None)
        if isinstance(last, dict) and last.get("aux"):
            frame = draw_aux(frame, last["aux"])
        if self._writer is None:
            import imageio_ffmpeg

            h, w = frame.shape[:2]
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = imageio_ffmpeg.write_frames(str(self._tmp), (w, h), fps=self.fps, codec="libx264",
                                                       pix_fmt_out="yuv420p", macro_block_size=16, quality=7)
            self._writer.send(None)
        self._writer.send(np.ascontiguousarray(frame))

    def close(self) -> None:
        """Finish the MP4 and give it its final name (a complete episode)."""
        if self._writer is not None:
            self._writer.close()
            os.replace(self._tmp, self.path)
            self._writer = None

    def abandon(self) -> None:
        """Stop writing and delete the partial ``.tmp.mp4`` (an episode that raised): no file of
        the final name is made, so a cut-off video never looks like a complete episode's."""
        if self._writer is not None:
            try:
                self._writer.close()
            finally:
                self._writer = None
                self._tmp.unlink(missing_ok=True)


class _RayWorker:
    """One Ray actor = one env, renderer and policy, like a local worker process."""

    def __init__(self, cfg: EvalConfig):
        _worker_init(cfg)

    def run(self, job):
        return _worker_run(job)


def _ray_map(cfg: EvalConfig, jobs: list):
    """Yield episode records from Ray actors, in job order (the cluster must have uniwam-sim
    installed in the same version; a local instance uses this Python)."""
    try:
        import ray
        from ray.util import ActorPool
    except ImportError:
        raise UniwamError("--ray needs Ray: pip install 'uniwam-sim[ray]'") from None
    if not ray.is_initialized():
        if cfg.ray == "local":
            ray.init(num_cpus=cfg.workers, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=cfg.ray, include_dashboard=False, log_to_driver=False)
    actor = ray.remote(num_cpus=1)(_RayWorker)
    pool = ActorPool([actor.remote(cfg) for _ in range(cfg.workers)])
    yield from pool.map(lambda a, job: a.run.remote(job), jobs)


def evaluate(cfg: EvalConfig, out_dir: str | os.PathLike | None = None, *, progress: bool = True,
             initial_configs: list[dict] | None = None) -> dict:
    """Run ``cfg.episodes`` episodes (in ``cfg.workers`` processes) and return the results dict.

    With ``out_dir``, writes ``results.json``, ``results.md``, ``trajectories.png`` and the
    MP4s of ``cfg.video_episodes``. ``initial_configs`` replays recorded starts (one per episode).
    """
    if initial_configs is not None and len(initial_configs) != cfg.episodes:
        raise ValueError(f"got {len(initial_configs)} initial configs for {cfg.episodes} episodes")
    out = str(out_dir) if out_dir is not None else None
    if out and any(0 <= i < cfg.episodes for i in cfg.video_episodes):
        try:  # checked here, not at the first video frame minutes into an episode
            import imageio_ffmpeg  # noqa: F401
        except ImportError as e:
            raise UniwamError(f"MP4s of episodes {list(cfg.video_episodes)} need imageio-ffmpeg, which is not "
                              "installed (pip install imageio-ffmpeg); or ask for none (eval --videos 0, "
                              "EvalConfig(video_episodes=()))") from e
    if out:
        Path(out).mkdir(parents=True, exist_ok=True)
    jobs = [(i, out, initial_configs[i] if initial_configs else None) for i in range(cfg.episodes)]
    done = _Resume(cfg, out) if out else None
    records = done.load(jobs) if done else []
    if records:
        print(f"eval: resuming in {out}: {len(records)} of {cfg.episodes} episodes already done", file=sys.stderr)
    todo = [j for j in jobs if not done or j[0] not in done.indices]
    bar = tqdm(total=cfg.episodes, initial=len(records), desc=f"eval {cfg.policy} on {cfg.task}", unit="ep",
               disable=not progress)
    t0 = time.perf_counter()

    def keep(rec: dict) -> None:
        records.append(rec)
        if done:
            done.save(rec, jobs[rec["index"]][2])
        bar.update()

    if not todo:
        pass  # every episode was saved by an earlier, interrupted run
    elif cfg.ray is not None:
        for rec in _ray_map(cfg, todo):
            keep(rec)
    elif cfg.workers == 1:
        _worker_init(cfg)
        try:
            for job in todo:
                keep(_worker_run(job))
        finally:
            _WORKER["env"].close()
            _WORKER.clear()
    else:
        import multiprocessing as mp
        from concurrent.futures import as_completed

        with ProcessPoolExecutor(min(cfg.workers, len(todo)), mp_context=mp.get_context("spawn"),
                                 initializer=_worker_init, initargs=(cfg,)) as pool:
            # as completed, not in order: every finished episode is saved at once
            for fut in as_completed([pool.submit(_worker_run, job) for job in todo]):
                keep(fut.result())
    bar.close()
    records.sort(key=lambda r: r["index"])
    results = {
        "config": to_plain({k: v for k, v in cfg.__dict__.items()}),
        "summary": metrics.summarize(records),
        "episodes": records,
        "wall_s": time.perf_counter() - t0,
        "torch_threads": cpu_torch_threads(cfg),
        # CPU scores depend on the CPU's SIMD level as well as on the thread count
        "machine": machine.describe(**_gpu(cfg)),
    }
    if len(todo) < len(jobs):
        results["resumed_episodes"] = len(jobs) - len(todo)  # wall_s counts this run only
    if out:
        write_results(results, out)
        done.clear()
    return results


class _Resume:
    """Per-episode records of an evaluation in progress, under ``out_dir/partial/<key>/``.

    Each finished episode is written at once (atomically), so an interrupted evaluation -- a
    killed job, a time limit -- reruns only the episodes it lacks. A saved record is reused only
    when everything that decides the episode matches: the task, embodiment, policy (and its
    files' modification times), seed, render quality, execution steps, device, sampler mode, env
    kwargs and the episode's recorded start. The episode count and worker count may change between runs.
    """

    def __init__(self, cfg: EvalConfig, out_dir: str):
        import hashlib

        decides = {k: v for k, v in to_plain(cfg.__dict__).items()
                   if k not in ("episodes", "workers", "video_episodes", "record", "ray")}
        if decides.get("policy_mode") == "eager":  # the default keeps the keys of runs made before it existed
            del decides["policy_mode"]
        decides["policy_files"] = _policy_stamp(cfg.policy)
        self._key = hashlib.sha256(json.dumps(decides, sort_keys=True, default=str).encode()).hexdigest()[:16]
        self.dir = Path(out_dir) / "partial" / self._key  # one folder per configuration
        self.indices: set[int] = set()

    def _path(self, index: int) -> Path:
        return self.dir / f"episode_{index:05d}.json"

    @staticmethod
    def _init_key(init) -> str:
        return json.dumps(to_plain(init), sort_keys=True, default=str)

    def load(self, jobs: list) -> list[dict]:
        records = []
        for index, _, init in jobs:
            try:
                saved = json.loads(self._path(index).read_text())
            except (OSError, ValueError):
                continue  # absent, or cut short before the atomic rename: run it again
            if saved.get("key") == self._key and saved.get("init") == self._init_key(init):
                records.append(saved["record"])
                self.indices.add(index)
        return records

    def save(self, rec: dict, init) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        write_text_atomic(self._path(rec["index"]),
                          json.dumps({"key": self._key, "init": self._init_key(init), "record": rec}))

    def clear(self) -> None:
        """Drop this run's partial records once ``results.json`` holds them (another
        configuration's saved episodes stay)."""
        import shutil

        shutil.rmtree(self.dir, ignore_errors=True)
        try:
            self.dir.parent.rmdir()  # ``partial/``, when no other configuration left episodes
        except OSError:
            pass


def _policy_stamp(policy: str) -> dict:
    """Modification times of a policy path's files (a retrained checkpoint in the same directory
    must not reuse the old one's episodes); {} for the built-in policy names."""
    p = Path(policy)
    if not p.exists():
        return {}
    files = [p] if p.is_file() else sorted(f for f in p.iterdir() if f.is_file())
    return {f.name: f.stat().st_mtime_ns for f in files}


def results_table(rows: list[tuple[str, dict]]) -> str:
    """Markdown table in the report's MAP-Bench layout: E_pos (cm) and E_head (deg) by range."""
    head = "| Policy | Short E_pos | Short E_head | Mid E_pos | Mid E_head | Long E_pos | Long E_head | Overall E_pos | Overall E_head | SR (95% CI) |"
    sep = "|" + "---|" * 10

    def f(v, nd):
        return "–" if v is None else f"{v:.{nd}f}"

    lines = [head, sep]
    for name, s in rows:
        cells = []
        for r in ("short", "mid", "long", "overall"):
            cells += [f(s["E_pos_cm"][r], 2), f(s["E_head_deg"][r], 2)]
        sr = s.get("success")
        sr_cell = "–" if not sr else f"{100 * sr['rate']:.1f}% [{100 * sr['ci95'][0]:.1f}, {100 * sr['ci95'][1]:.1f}]"
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {sr_cell} |")
    return "\n".join(lines)


def write_results(results: dict, out_dir: str | os.PathLike) -> None:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "results.json", json.dumps(results, indent=1))
    cfg, s = results["config"], results["summary"]
    reasons: dict[str, int] = {}
    for ep in results["episodes"]:
        reasons[ep["stop_reason"]] = reasons.get(ep["stop_reason"], 0) + 1
    md = [
        f"# {cfg['task']} on {cfg['embodiment']}: policy `{cfg['policy']}`",
        "",
        f"{s['counts']['total']} episodes (short {s['counts']['short']}, mid {s['counts']['mid']}, "
        f"long {s['counts']['long']}), seed {cfg['seed']}. Position error in cm, heading error in degrees; "
        "ranges by initial distance to the MAP (short < 1.5 m, mid 1.5-3.5 m, long >= 3.5 m); "
        "Overall is the mean of the ranges present.",
        "",
        results_table([(cfg["policy"], s)]),
        "",
        "Stop reasons: " + ", ".join(f"{k}: {v}" for k, v in sorted(reasons.items())),
        "",
    ]
    if "machine" in results:  # results written before the machine was recorded have none
        m = results["machine"]
        threads = results.get("torch_threads")
        md += [f"Machine: {m['cpu']} ({m['cpu_simd']}), {m['cores_available']} cores"
               + (f", torch on {threads} CPU thread(s)" if threads else "")
               + (f", {m['gpu']}" if m.get("gpu") else "")
               + f", torch {m.get('torch', '-')}, MuJoCo {m.get('mujoco', '-')}.", ""]
    write_text_atomic(out / "results.md", "\n".join(md))
    if cfg["task"] == "map-nav":  # top-down plots need the procedural room of map-nav
        from .viz import plot_trajectories

        plot_trajectories(results, out / "trajectories.png")
