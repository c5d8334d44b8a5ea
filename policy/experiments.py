"""Ablation studies: train a list of arms, evaluate each closed loop, tabulate (issue 6).

An :class:`Arm` is a label plus variant names of :mod:`uniwam_policy.variants` (and optionally a
fraction of MAP-Data); a :class:`Study` fixes everything else: preset, data, training steps,
evaluation tasks and episodes, seed, device. :func:`run_study` trains every arm through
``uniwam_policy.train.main`` (the ``uniwam-sim train`` entry point), evaluates it with
``uniwam_sim.evaluate.evaluate`` on every task from the same seeded starts, and returns (and
writes as ``results.json`` / ``results.md`` under ``out_dir``) one row per arm: E_pos / E_head by
range with Overall, pooled over the tasks, success rate with its 95 % Wilson interval where the
tasks score success (manipulation, mobile manipulation), parameter count, steps, wall times and
the device name. ``Arm.zero()`` (stand still) and ``Arm.expert()`` (the scripted expert) are
reference rows that are evaluated but not trained::

    from uniwam_policy.experiments import Arm, Study, run_study, results_table
    study = Study("mapbench", arms=(Arm("UniWAM-Base"), Arm("velocity", ("velocity_actions",)),
                                    Arm.zero(), Arm.expert()),
                  preset="tiny", data=("data/bench_train", "data/demos"), steps=30,
                  tasks=("map-nav",), episodes=2)
    res = run_study(study, "runs/study")
    print(results_table(res))

**Caching and resume.** Runs live under ``cache_dir`` (default ``out_dir/cache``), keyed by what
determines them: a training run by the resolved model config, the data (file names and sizes),
steps, seed and training overrides, so arms (or studies sharing a ``cache_dir``) with the same
recipe share one checkpoint; an evaluation by checkpoint step, task, episodes, seed and env
options. An arm whose checkpoint has reached ``steps`` and whose evaluations exist is not rerun;
an interrupted training (or one stopped by ``max_minutes``) resumes from its directory.

**MAP-Data fraction.** ``Arm(mapdata_fraction=f)`` trains on ``Study.data`` plus a deterministic
subset of the ``Study.mapdata`` npz files: the MAP-Data targets (episodes of one target form a
group, as in the report's scaling table) are ranked by a seeded hash and the first
``round(f * n_targets)`` are kept, so the 25 % subset lies inside the 50 % one. The subset is one
sampler source whose weight is the total weight of the ``mapdata`` entries, so the mixture ratio
between MAP-Data and the other sources and the number of steps and batch size (the budget) do not
depend on ``f``; ``f = 0`` drops the MAP-Data source. An arm with ``mapdata_fraction=None`` uses
the ``mapdata`` directories whole.

**Source weights and the mixture ratio.** Each ``--data`` directory is one sampler source with a
weight alpha_d (default 1; the sampler draws source d with probability alpha_d / sum alpha). A
``Study.data`` / ``Study.mapdata`` entry may be ``DIR:WEIGHT``, as for ``uniwam-sim train --data``;
the weight is part of the training cache key. ``Study.mixture=(task, mapdata)`` fixes the ratio of
the two groups instead: the ``data`` sources then weigh ``task`` in total and the MAP-Data sources
(the fraction subset, or the ``mapdata`` dirs whole) ``mapdata`` in total, each group split in
proportion to its entries' own weights. The report's UniWAM-Scaled draws MAP-Data and task data
7:3, i.e. ``mixture=(3, 7)``: with two task dirs and the subset, ``--data A:1.5 --data B:1.5
--data SUBSET:7.0``, whatever ``f``. With one group empty (``f = 0``) there is nothing to mix and
the remaining sources keep their own weights, so the 0 % arm is the same run as a study without a
mixture. Joint-sampling variants draw sources by window count and ignore the weights (see
``uniwam_policy.sampler``), so a weighted arm of one is an error.

**Training seed.** ``Arm(train_seed=n)`` trains that arm with seed ``n`` instead of
``Study.seed`` (a separate run in the cache) and still scores it from the study's starts, so
``Arm("Base, seed 1", train_seed=1)`` beside ``Arm("Base")`` gives the seed-to-seed spread, paired
episode by episode.

**Variants not there yet.** A variant name missing from ``uniwam_policy.variants.NAMES`` at run
time skips its arm with a note in the table (it is not an error).

:func:`prepare_tiny_data` makes (and caches) the small datasets of the notebooks' ``tiny``
setting. This module imports ``uniwam_sim`` only inside the functions that evaluate or generate
data, so ``import uniwam_policy.experiments`` stays free of the simulator.
"""

from __future__ import annotations

import dataclasses
import glob
import hashlib
import io
import json
import math
import os
import re
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

__all__ = [
    "Arm", "FRACTIONS", "Study", "device_name", "export_bench_split", "figure_png", "known_variants",
    "load_results", "mapdata_groups", "mapdata_subset", "param_count", "plot_results", "prepare_tiny_data",
    "MM_TASKS", "notebook_data", "notebook_paths", "repo_root", "results_table", "run_study", "scale_note",
    "select_fraction", "show", "task_info", "tasks_table",
]

FRACTIONS = (0.0, 0.25, 0.5, 1.0)
REFERENCE_KINDS = ("zero", "expert")
RANGES = ("short", "mid", "long", "overall")
# MAP-Data episode ids: s<seed>-<scene>-<target>-<episode> (uniwam_sim.mapdata.generate.episode_id)
_MAPDATA_ID = re.compile(r"^(s\d+-\d+-\d+)-\d+$")


# ----------------------------------------------------------------------------------- spec
def _tuple(x) -> tuple:
    if x is None:
        return ()
    if isinstance(x, (str, os.PathLike)):
        return (str(x),)
    return tuple(str(v) if isinstance(v, os.PathLike) else v for v in x)


@dataclass(frozen=True)
class Arm:
    """One row of a study. ``kind`` is ``train`` (a UniWAM variant) or a reference row:
    ``zero`` (stand still) or ``expert`` (the task's scripted expert), evaluated only."""

    label: str
    variants: tuple[str, ...] = ()
    mapdata_fraction: float | None = None
    kind: str = "train"
    # another training seed for this arm (None: the study's); evaluation starts stay the study's,
    # so a Base arm under seed 1 is paired with Base on the same episodes: the seed-to-seed spread
    train_seed: int | None = None

    def __post_init__(self):
        object.__setattr__(self, "variants", _tuple(self.variants))
        if not self.label:
            raise ValueError("an arm needs a label")
        if self.kind not in ("train", *REFERENCE_KINDS):
            raise ValueError(f"arm kind must be 'train', 'zero' or 'expert'; got {self.kind!r}")
        if self.mapdata_fraction is not None:
            f = float(self.mapdata_fraction)
            if not any(math.isclose(f, v) for v in FRACTIONS):
                raise ValueError(f"mapdata_fraction must be one of {FRACTIONS} or None; got {self.mapdata_fraction!r}")
            object.__setattr__(self, "mapdata_fraction", f)
        if self.train_seed is not None and (isinstance(self.train_seed, bool) or not isinstance(self.train_seed, int)
                                            or self.train_seed < 0):
            raise ValueError(f"train_seed must be a non-negative int or None; got {self.train_seed!r}")
        if self.kind != "train" and (self.variants or self.mapdata_fraction is not None
                                     or self.train_seed is not None):
            raise ValueError(f"reference arm {self.label!r} ({self.kind}) takes no variants, data fraction or train seed")

    @classmethod
    def zero(cls, label: str = "stand still (zero)") -> Arm:
        return cls(label, kind="zero")

    @classmethod
    def expert(cls, label: str = "scripted expert") -> Arm:
        return cls(label, kind="expert")

    def to_json(self) -> dict:
        return dataclasses.asdict(self) | {"variants": list(self.variants)}


@dataclass(frozen=True)
class Study:
    """Everything an ablation fixes across its arms.

    ``data``: episode dirs (``*.npz``) every trained arm uses; ``mapdata``: MAP-Data npz dirs, used
    whole or as a fraction (see the module docstring). ``episodes``: closed-loop episodes per arm
    and task (``reference_episodes`` for the zero / expert rows, default the same). All arms are
    evaluated from the same seeded starts (``eval_seed``, default ``seed``). ``env_kwargs`` go to
    the env (e.g. ``{"image_size": (96, 80)}``); ``video`` writes episode 0's nav-camera MP4.
    ``setting`` is a free label for the scale statement (``tiny``, ``full``). ``data`` and
    ``mapdata`` entries may be ``DIR:WEIGHT`` (source weights); ``mixture`` = (task-data share,
    MAP-Data share), e.g. ``(3, 7)``, fixes the ratio of the two groups' total weights (see the
    module docstring).
    """

    name: str
    arms: tuple[Arm, ...]
    preset: str = "tiny"
    data: tuple[str, ...] = ()
    mapdata: tuple[str, ...] = ()
    steps: int = 30
    tasks: tuple[str, ...] = ("map-nav",)
    episodes: int = 2
    seed: int = 0
    device: str = "cpu"
    batch_size: int | None = None
    tokenizer_steps: int | None = None
    max_minutes: float | None = None
    train_args: tuple[str, ...] = ()
    eval_seed: int | None = None
    eval_workers: int = 1
    eval_device: str | None = None
    eval_policy_mode: str = "eager"  # the trained arms' sampler (uniwam_sim.evaluate.EvalConfig.policy_mode)
    reference_episodes: int | None = None
    env_kwargs: dict = field(default_factory=dict)
    video: bool = False
    setting: str = "custom"
    mixture: tuple[float, float] | None = None  # (task-data share, MAP-Data share) of the source weights

    def __post_init__(self):
        for name in ("data", "mapdata", "tasks", "train_args"):
            object.__setattr__(self, name, _tuple(getattr(self, name)))
        if self.mixture is not None:
            object.__setattr__(self, "mixture", _check_mixture(self.mixture))
        for d in self.data:
            _parse_spec(d)  # a bad DIR:WEIGHT raises here, not when its arm trains
        md_weights = {_parse_spec(d)[1] for d in self.mapdata}
        if len(md_weights) > 1 and any(a.mapdata_fraction not in (None, 0.0) for a in self.arms):
            raise ValueError(f"a MAP-Data fraction merges the mapdata dirs into one source, so their weights must be "
                             f"equal; got {list(self.mapdata)}")
        object.__setattr__(self, "arms", tuple(self.arms))
        if not self.arms:
            raise ValueError("a study needs at least one arm")
        labels = [a.label for a in self.arms]
        dup = sorted({x for x in labels if labels.count(x) > 1})
        if dup:
            raise ValueError(f"arm labels must be unique; repeated: {dup}")
        if not self.tasks:
            raise ValueError("a study needs at least one evaluation task")
        if self.steps < 1 or self.episodes < 1:
            raise ValueError(f"steps and episodes must be >= 1; got steps={self.steps}, episodes={self.episodes}")
        if any(a.mapdata_fraction not in (None, 0.0) for a in self.arms) and not self.mapdata:
            raise ValueError("arms with a MAP-Data fraction > 0 need Study.mapdata directories")
        from .inference import CPU_MODES

        if self.eval_policy_mode not in CPU_MODES and not str(self.eval_device or self.device).startswith("cuda"):
            raise ValueError(f"eval_policy_mode {self.eval_policy_mode!r} needs a CUDA evaluation device; "
                             f"got {self.eval_device or self.device!r} (on CPU use one of {CPU_MODES})")

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["arms"] = [a.to_json() for a in self.arms]
        return json.loads(json.dumps(d, default=list))


# ------------------------------------------------------------------------- small helpers
def _slug(text: str, n: int = 40) -> str:
    s = re.sub(r"[^A-Za-z0-9._-]+", "-", text).strip("-._")
    return (s or "x")[:n]


def _hash(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:12]


def _write_json(path: Path, obj) -> None:
    from .checkpoint import write_text_atomic

    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(str(path), json.dumps(obj, indent=1, default=str))


def _read_json(path: Path):
    return json.loads(Path(path).read_text())


def _parse_spec(spec: str) -> tuple[str, float]:
    """``DIR[:WEIGHT]`` -> (DIR, WEIGHT), as ``uniwam-sim train --data`` reads it."""
    from .train import _split_weight

    return _split_weight(str(spec))


def _spec(d: str, weight: float) -> str:
    """The ``--data`` argument of dir ``d`` with source weight ``weight`` (bare ``d`` for 1)."""
    return d if weight == 1.0 else f"{d}:{weight!r}"


def _check_mixture(mixture) -> tuple[float, float]:
    try:
        a, b = (float(x) for x in mixture)
    except (TypeError, ValueError):
        raise ValueError(f"mixture must be two numbers (task-data share, MAP-Data share); got {mixture!r}") from None
    if not (math.isfinite(a) and math.isfinite(b) and a > 0 and b > 0):
        raise ValueError(f"mixture shares must be finite and > 0; got {mixture!r}")
    return a, b


def _npz_files(dirs: Sequence[str]) -> list[str]:
    """Every ``*.npz`` below ``dirs`` (``DIR[:WEIGHT]`` entries; as the training loader reads
    them), absolute, sorted."""
    out = []
    for spec in dirs:
        d = _parse_spec(spec)[0]
        if not os.path.isdir(d):
            raise ValueError(f"data directory not found: {d!r}")
        out += sorted(os.path.abspath(p) for p in glob.glob(os.path.join(d, "**", "*.npz"), recursive=True))
    return out


def _data_identity(specs: Sequence[str]) -> list:
    """What a training run's data is, for cache keys: per ``DIR[:WEIGHT]`` entry, its npz names
    and sizes, and its source weight where that is not 1 (so unweighted runs keep their keys)."""
    ident = []
    for spec in specs:
        d, w = _parse_spec(spec)
        files = [[os.path.relpath(f, d), os.path.getsize(f)] for f in _npz_files([d])]
        ident.append(files if w == 1.0 else {"files": files, "weight": w})
    return ident


def device_name(device: str = "cpu") -> str:
    """Human-readable name of ``device`` (the GPU's name, or the CPU model and core count)."""
    if str(device).startswith("cuda"):
        try:
            import torch

            idx = int(str(device).split(":")[1]) if ":" in str(device) else 0
            return torch.cuda.get_device_name(idx)
        except Exception as e:  # noqa: BLE001 - a name is informative only
            return f"{device} (name unavailable: {type(e).__name__})"
    from uniwam_sim.machine import cpu_model  # lazily: the model code needs no simulator

    return f"CPU {cpu_model()} ({os.cpu_count()} cores)"


def param_count(run_dir) -> int | None:
    """Parameters of the UniWAM model in a checkpoint dir (built on the meta device; the frozen
    video tokenizer is not counted)."""
    p = Path(run_dir) / "config.json"
    if not p.is_file():
        return None
    import torch

    from .config import UniWAMConfig
    from .model import UniWAM

    cfg = UniWAMConfig.from_dict(_read_json(p))
    with torch.device("meta"):
        model = UniWAM(cfg)
    return int(sum(t.numel() for t in model.parameters()))


def known_variants() -> tuple[str, ...]:
    """``uniwam_policy.variants.NAMES`` as it is now."""
    from . import variants

    return tuple(variants.NAMES)


def task_info(task: str) -> dict:
    """``{"id", "embodiment", "category"}`` of a task (``uniwam-sim tasks --json``)."""
    from uniwam_sim.registry import task_table

    for row in task_table():
        if row["id"] == task:
            return row
    raise ValueError(f"unknown task {task!r}; see `uniwam-sim tasks`")


# ------------------------------------------------------------------- MAP-Data fractions
def mapdata_groups(files: Sequence[str], group: str = "target") -> dict[str, list[str]]:
    """Group npz paths: ``target`` puts the episodes of one MAP-Data target together (ids
    ``s<seed>-<scene>-<target>-<episode>``; a file whose name does not parse is its own group),
    ``file`` makes every file a group."""
    if group not in ("target", "file"):
        raise ValueError(f"group must be 'target' or 'file'; got {group!r}")
    out: dict[str, list[str]] = {}
    for f in sorted(files):
        stem = Path(f).name[: -len(".npz")] if f.endswith(".npz") else Path(f).name
        m = _MAPDATA_ID.match(stem) if group == "target" else None
        out.setdefault(m.group(1) if m else stem, []).append(f)
    return out


def select_fraction(files: Sequence[str], fraction: float, seed: int = 0, group: str = "target") -> list[str]:
    """A deterministic subset of ``files``: the groups (see :func:`mapdata_groups`) ranked by
    ``sha256(seed:group)``, the first ``round(fraction * n_groups)`` kept (at least one when
    ``fraction > 0``); nested (a smaller fraction's subset lies inside a larger one's) and
    independent of the order ``files`` come in. Returns the kept paths, sorted."""
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"fraction must be in [0, 1]; got {fraction}")
    groups = mapdata_groups(files, group)
    if fraction == 0.0 or not groups:
        return []
    ranked = sorted(groups, key=lambda g: (hashlib.sha256(f"{seed}:{g}".encode()).hexdigest(), g))
    k = max(1, min(len(ranked), math.floor(fraction * len(ranked) + 0.5)))
    return sorted(f for g in ranked[:k] for f in groups[g])


def mapdata_subset(dirs: Sequence[str], fraction: float, out_root, seed: int = 0, group: str = "target") -> dict:
    """Materialize :func:`select_fraction` of the npz files below ``dirs`` as a directory of
    symlinks (copies where links fail) under ``out_root``; returns ``{"dir", "files", "groups",
    "total_files", "total_groups"}`` (``dir`` is None for an empty subset)."""
    files = _npz_files(dirs)
    keep = select_fraction(files, fraction, seed, group)
    n_groups = len(mapdata_groups(keep, group))
    info = {"dir": None, "files": len(keep), "groups": n_groups, "total_files": len(files),
            "total_groups": len(mapdata_groups(files, group)), "fraction": fraction}
    if not keep:
        return info
    key = _hash([fraction, seed, group, [[f, os.path.getsize(f)] for f in keep]])
    out = Path(out_root) / f"frac{int(round(100 * fraction)):03d}-{key}"
    if not (out / ".complete").is_file():
        if out.exists():
            shutil.rmtree(out)
        tmp = out.with_name(out.name + ".tmp")
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir(parents=True)
        roots = [os.path.abspath(d) for d in dirs]
        for f in keep:
            k = next(i for i, r in enumerate(roots) if f.startswith(r + os.sep))
            name = f"d{k}__" + os.path.relpath(f, roots[k]).replace(os.sep, "__")
            try:
                os.symlink(f, tmp / name)
            except OSError:
                shutil.copy2(f, tmp / name)
        _write_json(tmp / ".complete", {"files": [os.path.relpath(f) for f in keep]} | {k: v for k, v in info.items() if k != "dir"})
        os.replace(tmp, out)
    info["dir"] = str(out)
    return info


# ----------------------------------------------------------------------------- running
def _log_fn(log):
    if log is None:
        return lambda msg: print(f"[experiments] {msg}", file=sys.stderr, flush=True)
    return log


def _arm_data(study: Study, arm: Arm, cache: Path) -> tuple[list[str], dict | None]:
    """The ``--data`` arguments (``DIR`` or ``DIR:WEIGHT``) an arm trains on, and its MAP-Data
    subset info (None when it uses ``mapdata`` whole). Weights: the entries' own, or under
    ``study.mixture`` rescaled so each group sums to its share (see the module docstring)."""
    task = [_parse_spec(d) for d in study.data]
    mapdata = [_parse_spec(d) for d in study.mapdata]
    frac = None
    if arm.mapdata_fraction is not None:
        frac = mapdata_subset([d for d, _ in mapdata], arm.mapdata_fraction, cache / "subsets", seed=study.seed) \
            if mapdata else {"dir": None, "files": 0, "groups": 0, "total_files": 0, "total_groups": 0,
                             "fraction": arm.mapdata_fraction}
        mapdata = [(frac["dir"], sum(w for _, w in mapdata))] if frac["dir"] else []
    if study.mixture is not None and task and mapdata:
        def scaled(group, share):
            total = sum(w for _, w in group)
            return [(d, share * w / total) for d, w in group]

        task, mapdata = scaled(task, study.mixture[0]), scaled(mapdata, study.mixture[1])
    return [_spec(d, w) for d, w in task + mapdata], frac


def _train_key(study: Study, arm: Arm, data: list[str]) -> tuple[str, dict]:
    from .config import get_preset
    from .variants import apply

    cfg = apply(get_preset(study.preset), *arm.variants).to_dict()
    cfg.pop("name", None)
    weighted = [d for d in data if _parse_spec(d)[1] != 1.0]
    if weighted and cfg["train"]["joint_sampling"]:
        raise ValueError(f"arm {arm.label!r} uses joint sampling, which draws sources by window count and ignores "
                         f"the source weights of {weighted}")
    spec = {"config": cfg, "preset": study.preset, "data": _data_identity(data), "steps": study.steps,
            "seed": _arm_seed(study, arm), "batch_size": study.batch_size, "tokenizer_steps": study.tokenizer_steps,
            "train_args": list(study.train_args)}
    return _hash(spec), spec


def _arm_seed(study: Study, arm: Arm) -> int:
    """The seed an arm trains with (its own, else the study's)."""
    return study.seed if arm.train_seed is None else arm.train_seed


def _train_step(run_dir: Path) -> int:
    p = run_dir / "train_state.json"
    return int(_read_json(p).get("step", 0)) if p.is_file() else 0


def _train(study: Study, arm: Arm, data: list[str], run_dir: Path, progress: bool, log) -> dict:
    from .checkpoint import has_checkpoint
    from .train import main as train_main

    meta_path = run_dir / "experiment.json"
    meta = _read_json(meta_path) if meta_path.is_file() else {"train_wall_s": 0.0, "calls": []}
    if has_checkpoint(str(run_dir)) and _train_step(run_dir) >= study.steps:
        return meta | {"trained_now": False}
    argv = ["--preset", study.preset, "--steps", str(study.steps), "--seed", str(_arm_seed(study, arm)),
            "--out", str(run_dir), "--device", study.device]
    for d in data:
        argv += ["--data", d]
    for v in arm.variants:
        argv += ["--variant", v]
    if study.batch_size is not None:
        argv += ["--batch-size", str(study.batch_size)]
    if study.tokenizer_steps is not None:
        argv += ["--tokenizer-steps", str(study.tokenizer_steps)]
    if study.max_minutes is not None:
        argv += ["--max-minutes", str(study.max_minutes)]
    if not progress:
        argv.append("--no-progress")
    argv += list(study.train_args)
    start = _train_step(run_dir)
    log(f"train {arm.label!r}: uniwam-sim train {' '.join(argv)}" + (f" (resuming at step {start})" if start else ""))
    t0 = time.perf_counter()
    try:
        rc = train_main(argv)
    except SystemExit as e:  # argparse: e.g. a --variant the parser does not accept
        raise RuntimeError(f"uniwam-sim train exited with {e.code} for {arm.label!r}") from e
    if rc not in (0, None):
        raise RuntimeError(f"uniwam-sim train returned {rc} for {arm.label!r}")
    wall = time.perf_counter() - t0
    meta["train_wall_s"] = float(meta.get("train_wall_s", 0.0)) + wall
    meta["calls"] = [*meta.get("calls", []), {"from_step": start, "to_step": _train_step(run_dir), "wall_s": wall,
                                              "device": device_name(study.device)}]
    _write_json(meta_path, meta)
    return meta | {"trained_now": True}


def _eval_kwargs(study: Study) -> dict:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in sorted(study.env_kwargs.items())}


def _evaluate(study: Study, policy: str, task: str, episodes: int, eval_dir: Path, progress: bool, log) -> dict:
    res_path = eval_dir / "results.json"
    if res_path.is_file():
        return _read_json(res_path)
    from uniwam_sim.evaluate import EvalConfig, evaluate

    info = task_info(task)
    cfg = EvalConfig(task=task, embodiment=info["embodiment"], policy=policy, episodes=episodes,
                     seed=study.seed if study.eval_seed is None else study.eval_seed, workers=study.eval_workers,
                     device=study.eval_device or study.device, video_episodes=(0,) if study.video else (),
                     env_kwargs=dict(study.env_kwargs),
                     policy_mode="eager" if policy in REFERENCE_KINDS else study.eval_policy_mode)
    log(f"eval {policy if policy in REFERENCE_KINDS else Path(policy).name} on {task}: {episodes} episodes")
    return evaluate(cfg, eval_dir, progress=progress)


def _task_entry(task: str, res: dict, eval_dir: Path) -> dict:
    cat = task_info(task)["category"]
    return {"category": cat, "summary": res["summary"], "episodes": len(res["episodes"]), "wall_s": res.get("wall_s"),
            "dir": str(eval_dir),
            "stop_reasons": _count(e.get("stop_reason") for e in res["episodes"])}


def _count(items) -> dict:
    out: dict = {}
    for x in items:
        out[str(x)] = out.get(str(x), 0) + 1
    return out


def run_study(study: Study, out_dir, *, cache_dir=None, progress: bool = False, on_error: str = "raise",
              log: Callable[[str], None] | None = None, train_only: bool = False, eval_only: bool = False) -> dict:
    """Train and evaluate every arm of ``study`` (skipping what the cache already holds).

    Returns the results dict (also written to ``out_dir/results.json`` and, as
    :func:`results_table`, ``out_dir/results.md``). ``on_error="record"`` turns a failing arm
    into an ``error`` row and goes on; ``"raise"`` (default) re-raises. ``train_only`` trains
    the arms and scores nothing (reference rows are skipped): several processes sharing one
    ``cache_dir`` can train arms side by side, and a later call evaluates from the cache.
    ``eval_only`` trains nothing: it scores only arms the cache holds trained to ``study.steps``
    (an arm short of them becomes a ``partial`` row with no scores), so arms scored side by side
    never go on training at different times and end on different budgets.
    """
    if train_only and eval_only:
        raise ValueError("train_only and eval_only exclude each other")
    from uniwam_sim import metrics

    if on_error not in ("raise", "record"):
        raise ValueError(f"on_error must be 'raise' or 'record'; got {on_error!r}")
    log = _log_fn(log)
    out = Path(out_dir)
    cache = Path(cache_dir) if cache_dir is not None else out / "cache"
    out.mkdir(parents=True, exist_ok=True)
    cache.mkdir(parents=True, exist_ok=True)
    names = known_variants()
    t_study = time.perf_counter()
    rows = []
    for arm in study.arms:
        row = {"label": arm.label, "kind": arm.kind, "variants": list(arm.variants),
               "mapdata_fraction": arm.mapdata_fraction, "train_seed": arm.train_seed, "status": "ok", "note": None, "params": None,
               "steps": study.steps if arm.kind == "train" else None, "steps_done": None, "train_wall_s": None,
               "trained_now": False, "eval_wall_s": 0.0, "run_dir": None, "data": None, "mapdata": None,
               "tasks": {}, "summary": None}
        missing = [v for v in arm.variants if v not in names]
        if missing:
            row.update(status="skipped", note=f"variant {', '.join(missing)} not in uniwam_policy.variants.NAMES yet")
            log(f"skip {arm.label!r}: {row['note']}")
            rows.append(row)
            continue
        if train_only and arm.kind != "train":
            row.update(status="skipped", note="train_only")
            rows.append(row)
            continue
        try:
            episodes = study.episodes
            if arm.kind == "train":
                data, frac = _arm_data(study, arm, cache)
                row["mapdata"] = frac
                row["data"] = data
                if not data:
                    raise ValueError(f"arm {arm.label!r} has no training data (Study.data and the MAP-Data subset are empty)")
                key, spec = _train_key(study, arm, data)
                # Named by the key alone: arms whose variants resolve to the same config share it.
                run_dir = cache / "train" / f"{_slug(study.preset)}-{key}"
                run_dir.mkdir(parents=True, exist_ok=True)
                if not (run_dir / "spec.json").is_file():
                    _write_json(run_dir / "spec.json", spec | {"first_arm": arm.to_json(), "study": study.name,
                                                               "data_dirs": data})
                if eval_only:
                    meta_path = run_dir / "experiment.json"
                    meta = (_read_json(meta_path) if meta_path.is_file() else {}) | {"trained_now": False}
                else:
                    meta = _train(study, arm, data, run_dir, progress, log)
                row.update(run_dir=str(run_dir), train_wall_s=meta.get("train_wall_s"), trained_now=meta["trained_now"],
                           steps_done=_train_step(run_dir))
                if eval_only and row["steps_done"] < study.steps:
                    row.update(status="partial", note=f"trained {row['steps_done']}/{study.steps} steps; eval_only "
                                                      "scores fully trained arms only (train it first)")
                    log(f"skip {arm.label!r}: {row['note']}")
                    rows.append(row)
                    continue
                row["params"] = param_count(run_dir)
                if row["steps_done"] < study.steps:  # stopped by max_minutes: scored as it is, resumed next run
                    row.update(status="partial", note=f"trained {row['steps_done']}/{study.steps} steps (max_minutes); "
                                                      "rerun to go on")
                policy = str(run_dir)
                eval_root = run_dir / "eval"
                step_tag = f"step{row['steps_done']}"
            else:
                episodes = study.reference_episodes or study.episodes
                policy = arm.kind
                eval_root = cache / "reference" / arm.kind
                step_tag = "ref"
            records = []
            for task in () if train_only else study.tasks:
                # Results do not depend on the worker count (episode seeds come from (seed, index)).
                ekey = _hash({"env": _eval_kwargs(study), "video": study.video,
                              "device": study.eval_device or study.device}
                             # named only when not eager, so the cells cached before it keep their keys
                             | ({"policy_mode": study.eval_policy_mode}
                                if arm.kind == "train" and study.eval_policy_mode != "eager" else {}))
                seed = study.seed if study.eval_seed is None else study.eval_seed
                eval_dir = eval_root / f"{task}-n{episodes}-seed{seed}-{step_tag}-{ekey}"
                res = _evaluate(study, policy, task, episodes, eval_dir, progress, log)
                row["tasks"][task] = _task_entry(task, res, eval_dir)
                row["eval_wall_s"] += float(res.get("wall_s") or 0.0)
                records += res["episodes"]
            row["summary"] = metrics.summarize(records) if records else None
        except Exception as e:  # noqa: BLE001 - recorded per arm when asked
            if on_error == "raise":
                raise
            row.update(status="error", note=f"{type(e).__name__}: {e}")
            log(f"arm {arm.label!r} failed: {row['note']}")
        rows.append(row)
    results = {
        "study": study.name,
        "spec": study.to_json(),
        "setting": study.setting,
        "device": device_name(study.device),
        "eval_device": device_name(study.eval_device or study.device),
        "tasks": {t: task_info(t) for t in study.tasks},
        "known_variants": list(names),
        "rows": rows,
        "wall_s": time.perf_counter() - t_study,
        "created": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    _write_json(out / "results.json", results)
    (out / "results.md").write_text(f"# {study.name}\n\n{scale_note(results)}\n\n{results_table(results)}\n\n"
                                    f"{tasks_table(results)}\n")
    return results


def load_results(out_dir) -> dict:
    return _read_json(Path(out_dir) / "results.json")


# ------------------------------------------------------------------------------ tables
def _f(v, nd: int = 2) -> str:
    return "–" if v is None else f"{v:.{nd}f}"


def _sr(s: dict | None) -> str:
    if not s:
        return "–"
    lo, hi = s["ci95"]
    return f"{100 * s['rate']:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}] (n={s['n']})"


def _params(n) -> str:
    if n is None:
        return "–"
    return f"{n / 1e9:.2f} B" if n >= 1e9 else f"{n / 1e6:.2f} M" if n >= 1e6 else f"{n / 1e3:.1f} k"


def _minutes(s) -> str:
    return "–" if s is None else f"{s / 60:.1f}"


def _data_cell(row: dict) -> str:
    m = row.get("mapdata")
    if row["kind"] != "train":
        return "–"
    if m is None:
        return "all"
    return f"{100 * m['fraction']:.0f}% ({m['groups']}/{m['total_groups']} targets)"


def results_table(results: dict) -> str:
    """Markdown: one row per arm, E_pos (cm) / E_head (deg) by range and Overall pooled over the
    study's tasks, SR with 95 % Wilson interval (when a task scores success), params, steps,
    MAP-Data share, wall times."""
    rows = results["rows"]
    has_sr = any(r.get("summary") and r["summary"].get("success") for r in rows) or any(
        t["category"] in ("manipulation", "mobile_manipulation") for t in results.get("tasks", {}).values())
    has_frac = any(r.get("mapdata_fraction") is not None for r in rows)
    head = ["Arm", "variants"] + (["MAP-Data"] if has_frac else []) + ["params", "steps"]
    head += [f"E_pos {r.capitalize()}" for r in RANGES] + [f"E_head {r.capitalize()}" for r in RANGES]
    head += (["SR (95% CI)"] if has_sr else []) + ["train min", "eval min", "status"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        s = r.get("summary") or {}
        kind = {"zero": "reference", "expert": "reference"}.get(r["kind"])
        variants = ", ".join(r["variants"]) or (kind or "(default)")
        steps = "–" if r["steps"] is None else (str(r["steps"]) if r["steps_done"] in (None, r["steps"])
                                               else f"{r['steps_done']}/{r['steps']}")
        cells = [r["label"], variants] + ([_data_cell(r)] if has_frac else []) + [_params(r["params"]), steps]
        cells += [_f((s.get("E_pos_cm") or {}).get(k)) for k in RANGES]
        cells += [_f((s.get("E_head_deg") or {}).get(k)) for k in RANGES]
        if has_sr:
            cells.append(_sr(s.get("success")))
        status = r["status"] if not r.get("note") else f"{r['status']}: {r['note']}"
        cells += [_minutes(r.get("train_wall_s")), _minutes(r.get("eval_wall_s")), status.replace("|", "/")]
        lines.append("| " + " | ".join(str(c) for c in cells) + " |")
    return "\n".join(lines)


def tasks_table(results: dict) -> str:
    """Markdown: per task and arm, episodes, E_pos / E_head Overall and SR (95 % CI)."""
    lines = ["| Arm | task | episodes | E_pos Overall | E_head Overall | SR (95% CI) | stop reasons |",
             "|---|---|---|---|---|---|---|"]
    for r in results["rows"]:
        for task, t in r.get("tasks", {}).items():
            s = t["summary"]
            reasons = ", ".join(f"{k}: {v}" for k, v in sorted(t.get("stop_reasons", {}).items()))
            lines.append(f"| {r['label']} | {task} | {t['episodes']} | {_f(s['E_pos_cm']['overall'])} | "
                         f"{_f(s['E_head_deg']['overall'])} | {_sr(s.get('success'))} | {reasons} |")
    return "\n".join(lines)


def scale_note(results: dict) -> str:
    """One paragraph: the scale the study ran at, and, for the tiny setting, that its numbers
    carry no meaning."""
    sp = results["spec"]
    trained = [r for r in results["rows"] if r["kind"] == "train" and r["status"] in ("ok", "partial")]
    steps = sorted({r["steps_done"] for r in trained if r["steps_done"] is not None})
    n_eps = {}
    for r in results["rows"]:
        for task, t in r.get("tasks", {}).items():
            n_eps.setdefault(task, set()).add(t["episodes"])
    eps = "; ".join(f"{task}: {'/'.join(str(n) for n in sorted(v))}" for task, v in n_eps.items()) or "none"
    skipped = [r["label"] for r in results["rows"] if r["status"] == "skipped"]
    errors = [r["label"] for r in results["rows"] if r["status"] == "error"]
    text = (f"**Scale:** setting `{results['setting']}`, preset `{sp['preset']}`, {sp['steps']} training steps per arm"
            f" (reached: {', '.join(map(str, steps)) or '–'}), seed {sp['seed']}, closed-loop episodes per arm and task "
            f"({eps}), training on {results['device']}, evaluation on {results['eval_device']}; study wall time "
            f"{results['wall_s'] / 60:.1f} min (cached runs are not re-timed).")
    if skipped:
        text += f" Skipped (variant not available yet): {', '.join(skipped)}."
    partial = [r["label"] for r in results["rows"] if r["status"] == "partial"]
    if partial:
        text += f" **Not fully trained yet** (max_minutes; rerun to resume): {', '.join(partial)}."
    if errors:
        text += f" **Failed:** {', '.join(errors)} (see the status column)."
    if results["setting"] == "tiny":
        text += ("\n\n**Tiny setting: these numbers are meaningless.** The models are trained for a few dozen steps "
                 "on a handful of episodes and scored on a couple of closed-loop episodes; the run only checks that "
                 "the pipeline works end to end. Run the `full` setting on a GPU for numbers.")
    return text


def plot_results(results: dict, *, x: str = "arm"):
    """A matplotlib figure: E_pos and E_head by range per arm (bars), and SR with its 95 % Wilson
    interval when scored. ``x="fraction"``: lines over the MAP-Data fraction instead (data
    scaling); reference rows become horizontal lines."""
    import matplotlib

    if "matplotlib.pyplot" not in sys.modules:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows = [r for r in results["rows"] if r.get("summary")]
    has_sr = any(r["summary"].get("success") for r in rows)
    ncols = 3 if has_sr else 2
    fig, axes = plt.subplots(1, ncols, figsize=(4.6 * ncols, 3.8), squeeze=False)
    axes = axes[0]
    metrics_ = (("E_pos_cm", "E_pos (cm)"), ("E_head_deg", "E_head (deg)"))
    if x == "fraction":
        trained = sorted((r for r in rows if r["kind"] == "train" and r["mapdata_fraction"] is not None),
                         key=lambda r: r["mapdata_fraction"])
        refs = [r for r in rows if r["kind"] != "train"]
        fr = [100 * r["mapdata_fraction"] for r in trained]
        for ax, (key, name) in zip(axes, metrics_, strict=False):
            for rng, style in zip(RANGES, ("o:", "s:", "^:", "o-"), strict=True):
                ys = [r["summary"][key][rng] for r in trained]
                if any(v is not None for v in ys):
                    ax.plot(fr, [np.nan if v is None else v for v in ys], style, label=rng, lw=2 if rng == "overall" else 1)
            for j, r in enumerate(refs):
                v = r["summary"][key]["overall"]
                if v is not None:
                    ax.axhline(v, color=f"C{5 + j}", ls="--", lw=1, label=f"{r['label']} (overall)")
            ax.set_xlabel("MAP-Data targets used (%)")
            ax.set_ylabel(name)
            ax.set_xticks(fr)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    else:
        labels = [r["label"] for r in rows]
        xs = np.arange(len(rows))
        w = 0.2
        for ax, (key, name) in zip(axes, metrics_, strict=False):
            for k, rng in enumerate(RANGES):
                ys = [r["summary"][key][rng] for r in rows]
                ax.bar(xs + (k - 1.5) * w, [0 if v is None else v for v in ys], w, label=rng,
                       color=f"C{k}", alpha=1.0 if rng == "overall" else 0.6)
            ax.set_xticks(xs, labels, rotation=30, ha="right", fontsize=8)
            ax.set_ylabel(name)
            ax.grid(axis="y", alpha=0.3)
            ax.legend(fontsize=7)
    if has_sr:
        ax = axes[-1]
        sr_rows = [r for r in rows if r["summary"].get("success")]
        xs = np.arange(len(sr_rows))
        rate = np.array([100 * r["summary"]["success"]["rate"] for r in sr_rows])
        lo = np.array([100 * r["summary"]["success"]["ci95"][0] for r in sr_rows])
        hi = np.array([100 * r["summary"]["success"]["ci95"][1] for r in sr_rows])
        ax.bar(xs, rate, 0.6, color="C2", alpha=0.7)
        ax.errorbar(xs, rate, yerr=[rate - lo, hi - rate], fmt="none", ecolor="k", capsize=4, lw=1)
        ax.set_xticks(xs, [r["label"] for r in sr_rows], rotation=30, ha="right", fontsize=8)
        ax.set_ylabel("SR (%) with 95% Wilson CI")
        ax.set_ylim(0, 100)
        ax.grid(axis="y", alpha=0.3)
    title = f"{results['study']} ({results['setting']} setting, preset {results['spec']['preset']})"
    if results["setting"] == "tiny":
        title += " - tiny: numbers meaningless"
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def figure_png(fig) -> bytes:
    """PNG bytes of a figure (for ``IPython.display.Image``, whatever the backend)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return buf.getvalue()


# ---------------------------------------------------------------------------- datasets
def export_bench_split(mapdata_dir, bench_dir, out_dir, canvas_hw: tuple[int, int] | None = None,
                       rest_frames: int = 24) -> dict:
    """npz exports of a MAP-Bench build (``uniwam-sim bench build``): ``bench_train`` (its
    training split), ``bench_eval`` (its evaluation split, held out from training) and
    ``mapdata_rest`` (MAP-Data episodes of the non-benchmark targets: the pool that MAP-Data
    fractions are drawn from), through ``uniwam_sim.mapdata.dataset.export_npz``. With
    ``canvas_hw`` the frames are stored at the policy's canvas size (resized by
    ``uniwam_policy.data.obs_canvas``, as the policy resizes the env's images), which keeps large
    datasets in memory during training; ``rest_frames`` of rest at the MAP follow each episode
    (so the model sees the near-zero chunks the stop rule waits for; the shipped checkpoint's
    recipe uses 24). Existing files are kept; returns the three dirs (None where the split is
    empty)."""
    from uniwam_sim.mapdata.dataset import export_npz

    out = Path(out_dir)
    paths = {}
    for name, split in (("bench_train", "train"), ("bench_eval", "eval"), ("mapdata_rest", "rest")):
        rows = [json.loads(x) for x in (Path(bench_dir) / f"{split}.jsonl").read_text().splitlines() if x.strip()]
        ids = sorted(r["id"] for r in rows)
        d = out / name
        todo = [i for i in ids if not (d / f"{i}.npz").is_file()]
        for i in range(0, len(todo), 64):  # in chunks: a killed export keeps what it wrote
            export_npz(mapdata_dir, d, ids=todo[i:i + 64], canvas_hw=canvas_hw, rest_frames=rest_frames)
        paths[name] = str(d) if ids else None
    return paths


def prepare_tiny_data(root, *, task: str = "mm-storage-box", seed: int = 0, image_size=(96, 80), targets: int = 6,
                      episodes_per_target: int = 2, bench_targets: int = 2, demos: int = 1, demo_range: str | None = "short",
                      progress: bool = False, log: Callable[[str], None] | None = None) -> dict:
    """Small datasets for the ``tiny`` setting, made once and cached under ``root``.

    - ``mapdata``: MAP-Data of the ``debug`` preset (one room) at ``image_size``, ``targets``
      targets x ``episodes_per_target`` episodes; ``bench``: its MAP-Bench build with
      ``bench_targets`` benchmark targets; ``bench_train`` / ``bench_eval`` / ``mapdata_rest``: npz
      exports (see :func:`export_bench_split`);
    - ``demos``: ``demos`` scripted demos of the mobile-manipulation ``task`` at ``image_size``
      (starting in the ``demo_range`` distance range: short keeps them quick), labelled
      (``label-eef``) and exported to npz as ``demos_npz``.

    Returns a dict of those paths plus ``task``. A rerun with the same arguments returns at once.
    """
    import dataclasses as dc

    log = _log_fn(log)
    root = Path(root).resolve()
    params = {"task": task, "seed": seed, "image_size": list(image_size), "targets": targets,
              "episodes_per_target": episodes_per_target, "bench_targets": bench_targets, "demos": demos,
              "demo_range": demo_range, "version": 2}
    marker = root / "tiny_data.json"
    path_keys = ("mapdata", "bench", "bench_train", "bench_eval", "mapdata_rest", "demos", "demos_npz")
    if marker.is_file():  # paths are stored relative to root, so a copied cache still works
        done = _read_json(marker)
        paths = {k: (None if v is None else str(root / v)) if k in path_keys else v for k, v in done["paths"].items()}
        if done.get("params") == params and all(paths.get(k) is None or Path(paths[k]).exists() for k in path_keys):
            return paths
    t0 = time.perf_counter()
    from uniwam_sim.datagen.demos import DemoConfig
    from uniwam_sim.datagen.demos import generate as gen_demos
    from uniwam_sim.datagen.export import export_npz as export_demos
    from uniwam_sim.datagen.labels import label_dataset
    from uniwam_sim.mapdata.bench import BenchConfig, build_bench
    from uniwam_sim.mapdata.generate import PRESETS
    from uniwam_sim.mapdata.generate import generate as gen_mapdata

    md = root / "mapdata"
    cfg = dc.replace(PRESETS["debug"], targets_per_scene=targets, episodes_per_target=episodes_per_target, seed=seed,
                     image_size=tuple(image_size))
    log(f"tiny data: MAP-Data debug preset, {targets} targets x {episodes_per_target} episodes -> {md}")
    gen_mapdata(cfg, md, workers=1, progress=progress)
    bench = root / "bench"
    if not (bench / "meta.json").is_file():
        build_bench(md, bench, BenchConfig(seed=seed, bench_targets=bench_targets))
    paths = {"mapdata": str(md), "bench": str(bench)} | export_bench_split(md, bench, root / "npz")
    demo_dir = root / "demos"
    log(f"tiny data: {demos} demo(s) of {task} -> {demo_dir}")
    gen_demos(DemoConfig(task=task, episodes=demos, seed=seed, out=str(demo_dir), image_size=tuple(image_size),
                         range=demo_range), progress=progress)
    label_dataset(demo_dir, progress=progress)
    demo_npz = root / "npz" / "demos"
    if not any(demo_npz.glob("*.npz")):
        export_demos(demo_dir, demo_npz)
    paths |= {"demos": str(demo_dir), "demos_npz": str(demo_npz), "task": task}
    rel = {k: (None if v is None else os.path.relpath(v, root)) if k in path_keys else v for k, v in paths.items()}
    _write_json(marker, {"params": params, "paths": rel, "wall_s": time.perf_counter() - t0})
    log(f"tiny data ready in {time.perf_counter() - t0:.0f} s")
    return paths


# ---------------------------------------------------------------------------- notebooks
MM_TASKS = ("mm-storage-box", "mm-sort-cubes", "mm-clear-cups", "mm-pour")


def repo_root(start=None) -> Path:
    """The uniwam-sim checkout above ``start`` (default: the working directory), else ``start``."""
    here = Path(start or os.getcwd()).resolve()
    for d in (here, *here.parents):
        p = d / "pyproject.toml"
        if p.is_file() and 'name = "uniwam-sim"' in p.read_text():
            return d
    return here


def notebook_paths(name: str, setting: str, out=None, cache=None) -> tuple[Path, Path]:
    """(results dir, cache dir) of notebook ``name``: ``out`` / ``cache`` when given, else
    ``$UNIWAM_NB_OUT/<name>`` / ``$UNIWAM_NB_CACHE``, else ``runs/notebooks/<name>-<setting>`` /
    ``runs/notebooks/cache-<setting>`` in the checkout. The cache is shared by the notebooks, so
    a run that two studies have in common (the UniWAM-Base arm, the reference rows) is made once."""
    base = repo_root() / "runs" / "notebooks"
    if out is None:
        env = os.environ.get("UNIWAM_NB_OUT")
        out = Path(env) / name if env else base / f"{name}-{setting}"
    if cache is None:
        env = os.environ.get("UNIWAM_NB_CACHE")
        cache = Path(env) if env else base / f"cache-{setting}"
    return Path(out), Path(cache)


def _env_paths(value, var: str) -> tuple[str, ...]:
    """``$var`` or ``value`` as a tuple of paths (``os.pathsep``-separated in a string); relative
    paths are taken from the checkout's root, as the notebooks' defaults are."""
    v = os.environ.get(var) or value
    if v is None:
        return ()
    items = [p for p in v.split(os.pathsep) if p] if isinstance(v, str) else [str(p) for p in v]
    return tuple(p if os.path.isabs(p) else str(repo_root() / p) for p in items)


def notebook_data(setting: str, cache, *, mapdata=None, bench=None, demos_npz=None, preset: str = "small",
                  log=None) -> dict:
    """The datasets of a notebook: ``bench_train``, ``bench_eval``, ``mapdata_rest`` (npz dirs),
    ``demos_npz`` (tuple of npz dirs), ``task`` (a mobile-manipulation task the demos cover) and
    ``bench_meta``. ``tiny``: :func:`prepare_tiny_data` under ``cache/data``. ``full``: the given
    ``mapdata`` (a ``uniwam-sim mapdata`` dir), ``bench`` (its ``uniwam-sim bench build``) and
    ``demos_npz`` (exported labelled demos), each overridden by ``$UNIWAM_MAPDATA``,
    ``$UNIWAM_BENCH``, ``$UNIWAM_DEMOS_NPZ`` (``os.pathsep``-separated for several dirs); the
    MAP-Bench splits are exported to npz under ``cache/npz-full`` at ``preset``'s canvas size."""
    cache = Path(cache)
    if setting == "tiny":
        d = prepare_tiny_data(cache / "data", log=log)
        out = {k: d[k] for k in ("bench_train", "bench_eval", "mapdata_rest", "task")} | {"demos_npz": (d["demos_npz"],)}
        out["bench_meta"] = _read_json(Path(d["bench"]) / "meta.json")
        return out
    if setting != "full":
        raise ValueError(f"setting must be 'tiny' or 'full'; got {setting!r}")
    md, bd = _env_paths(mapdata, "UNIWAM_MAPDATA"), _env_paths(bench, "UNIWAM_BENCH")
    demos = _env_paths(demos_npz, "UNIWAM_DEMOS_NPZ")
    missing = [f"{n} ({v or 'unset'})" for n, v in (("UNIWAM_MAPDATA", md), ("UNIWAM_BENCH", bd), ("UNIWAM_DEMOS_NPZ", demos))
               if not v or not all(Path(p).is_dir() for p in v)]
    if missing:
        raise FileNotFoundError(
            "the full setting needs real data: " + ", ".join(missing) + ". Make it with `uniwam-sim mapdata ... --out "
            "MAPDATA`, `uniwam-sim bench build --data MAPDATA --out BENCH`, and per mobile-manipulation task `uniwam-sim "
            "demos --task T ... --out D && uniwam-sim label-eef --data D && uniwam-sim export npz --data D --out D_NPZ`")
    from .config import get_preset

    hw = get_preset(preset).tokenizer.canvas_hw
    split = export_bench_split(md[0], bd[0], cache / f"npz-full-{hw[1]}x{hw[0]}", canvas_hw=hw)
    return split | {"demos_npz": demos, "task": MM_TASKS[0], "bench_meta": _read_json(Path(bd[0]) / "meta.json")}


def show(results: dict, *, x: str = "arm") -> None:
    """Render a study in a notebook: the scale statement, the table, the per-task table and the
    plot (as a PNG, whatever the matplotlib backend)."""
    from IPython.display import Image, Markdown, display

    display(Markdown(scale_note(results)))
    display(Markdown(results_table(results)))
    display(Markdown("Per task:\n\n" + tasks_table(results)))
    import matplotlib.pyplot as plt

    fig = plot_results(results, x=x)
    display(Image(data=figure_png(fig), format="png"))
    plt.close(fig)
