"""Write the ablation notebooks of issue 6 from this script, so they stay diffable and reproducible.

    .venv/bin/python notebooks/_build.py            # (re)write notebooks/*.ipynb
    .venv/bin/python notebooks/_build.py --check    # exit 1 if a notebook differs from this script
    .venv/bin/python notebooks/_build.py --execute all --setting full   # run headless, keep the outputs

The notebooks are committed without outputs. Each has one parameter cell (tagged ``parameters``,
papermill-style) with ``SETTING = "tiny"`` (a CPU smoke run of a few minutes whose numbers mean
nothing) or ``"full"`` (the GPU study); ``$UNIWAM_NB_SETTING`` overrides it. The logic lives in
``uniwam_policy.experiments``; the cells only choose arms and scale and render the results.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import nbformat

HERE = Path(__file__).resolve().parent

PARAMS = '''\
# Parameters (papermill: this cell is tagged `parameters`). $UNIWAM_NB_SETTING overrides SETTING.
SETTING = "tiny"  # "tiny": CPU smoke run, a few minutes, numbers meaningless | "full": the GPU study
OUT = None  # results dir; default $UNIWAM_NB_OUT/<notebook>, else runs/notebooks/<notebook>-<setting>
CACHE = None  # datasets, checkpoints, evaluations shared by the notebooks; default $UNIWAM_NB_CACHE, else runs/notebooks/cache-<setting>
# Full setting only (relative to the checkout; $UNIWAM_MAPDATA, $UNIWAM_BENCH, $UNIWAM_DEMOS_NPZ override them):
MAPDATA = "runs/full/mapdata"  # `uniwam-sim mapdata ... --out runs/full/mapdata`
BENCH = "runs/full/bench"  # `uniwam-sim bench build --data runs/full/mapdata --out runs/full/bench`
DEMOS_NPZ = "runs/full/demos_npz"  # labelled demos of the mobile-manipulation tasks as npz (os.pathsep-separated dirs)
STEPS = None  # full: training steps per arm (default $UNIWAM_NB_STEPS or 10000)
EPISODES = None  # full: closed-loop episodes per arm and task (default $UNIWAM_NB_EPISODES or {episodes})
EVAL_WORKERS = None  # full: evaluation processes (default $UNIWAM_NB_EVAL_WORKERS or 8)
MAX_MINUTES = None  # full: wall-clock cap per training call (resumable; rerun the notebook to go on)
'''

SETUP = '''\
import os

import torch

from uniwam_policy import experiments as ex
from uniwam_policy.experiments import Arm, Study

SETTING = os.environ.get("UNIWAM_NB_SETTING") or SETTING
if SETTING not in ("tiny", "full"):
    raise ValueError(f"SETTING must be 'tiny' or 'full'; got {{SETTING!r}}")
STEPS = STEPS or int(os.environ.get("UNIWAM_NB_STEPS", 10000))
EPISODES = EPISODES or int(os.environ.get("UNIWAM_NB_EPISODES", {episodes}))
EVAL_WORKERS = EVAL_WORKERS or int(os.environ.get("UNIWAM_NB_EVAL_WORKERS", 8))
if SETTING == "tiny":
    torch.set_num_threads(1)  # steadier than 2 threads on a small shared CPU
out_dir, cache_dir = ex.notebook_paths("{name}", SETTING, OUT, CACHE)
data = ex.notebook_data(SETTING, cache_dir, mapdata=MAPDATA, bench=BENCH, demos_npz=DEMOS_NPZ)
print(f"setting {{SETTING}}: results in {{out_dir}}, cache in {{cache_dir}}")
print("MAP-Bench split:", {{k: v for k, v in data["bench_meta"]["counts"].items() if k.endswith("by_range") or k in ("train", "eval", "rest")}})
'''

# The tiny settings share their data, the UniWAM-Base run and the reference rows through the cache:
# stream (tiny) trains UniWAM-Base; mapbench and data_scaling reuse it (same config, data, budget).
TINY = 'dict(preset="tiny", steps=30, tokenizer_steps=3, device="cpu", env_kwargs={"image_size": (96, 80)})'
FULL = 'dict(preset="small", steps=STEPS, device="cuda", eval_workers=EVAL_WORKERS, video=True, max_minutes=MAX_MINUTES)'

RUN = '''\
results = ex.run_study(study, out_dir, cache_dir=cache_dir, on_error="record")
print(f"wrote {out_dir / 'results.json'} and {out_dir / 'results.md'}")
'''

NOTEBOOKS = {
    "stream_ablations": {
        "episodes": 40,
        "intro": """\
# Unified architectures: (a) unified tokens, (b) separate experts, (c) concatenated streams, (d) mixed-stream

The report's *Comparison of Unified Architectures* (Table "Architecture and sampling comparison on the four
Mobile Manipulation tasks"): four ways of unifying navigation and manipulation, trained on the same data
(UniWAM-Base: the MAP-Bench training split plus the mobile-manipulation demos) with the same budget, and scored
closed loop on the mobile-manipulation tasks: E_pos / E_head where the base stopped (by range, and Overall),
and success rate with 95 % Wilson intervals. (a)-(c) need both streams in every sample and use joint sampling;
(d) is run with joint and with independent sampling (the latter is UniWAM-Base).

Arms are named variants of `uniwam_policy.variants` (`a_unified`, `b_separate`, `c_concat`, `d_mixed_joint`,
`d_mixed_independent`); a name not there yet is skipped with a note. Runs are cached and resumable
(`uniwam_policy.experiments`).

**Settings.** `tiny` (default, CI): tiny preset, 30 steps, the data made by `prepare_tiny_data` (a dozen
MAP-Data episodes at 96x80, one demo of `mm-storage-box`), two arms, stand still and the expert, one episode each — a smoke
test whose numbers mean nothing. `full`: small preset on a GPU, `STEPS` steps, 40 episodes per task and arm on
the four `mm-*` tasks (160 per arm), all five arms, UniWAM-Base with robot-base-frame EEF targets (the report's EEF-frame ablation), and the stand-still and expert rows.
""",
        "study": '''\
if SETTING == "tiny":
    scale = {tiny} | dict(episodes=1, tasks=(data["task"],))
    arms = [
        Arm("(a) unified tokens", ["a_unified"]),
        Arm("(d) mixed-stream, indep. (UniWAM-Base)", ["d_mixed_independent"]),
        Arm.zero(),
        Arm.expert(),
    ]
else:
    scale = {full} | dict(episodes=EPISODES, tasks=ex.MM_TASKS)
    arms = [
        Arm("(a) unified tokens", ["a_unified"]),
        Arm("(b) separate experts", ["b_separate"]),
        Arm("(c) seq. concat.", ["c_concat"]),
        Arm("(d) mixed-stream, joint", ["d_mixed_joint"]),
        Arm("(d) mixed-stream, indep. (UniWAM-Base)", ["d_mixed_independent"]),
        # the report's EEF-frame ablation on UniWAM-Base: robot-base-frame instead of camera-frame targets
        Arm("(d) indep., base-frame EEF targets", ["d_mixed_independent", "eef_base"]),
        Arm.zero(),
        Arm.expert(),
    ]
study = Study("stream_ablations", arms=arms, data=(data["bench_train"], *data["demos_npz"]), seed=0,
              setting=SETTING, **scale)
print(f"{{len(arms)}} arms, preset {{study.preset}}, {{study.steps}} steps, {{study.episodes}} episodes per task on {{study.tasks}}")
''',
        "show": "ex.show(results)",
        "paper": """\
For comparison, the report's numbers (real robots, four Mobile Manipulation tasks, 40 trials each; Wan2.2-5B
backbone at 16xH200 scale — not reproducible here):

| Metric | (a) Unified tokens | (b) Sep. experts | (c) Seq. concat. | (d) Joint | (d) Indep. |
|---|---|---|---|---|---|
| E_pos (cm) | 22.0 | 19.7 | 22.1 | 18.6 | 17.1 |
| E_head (deg) | 7.49 | 6.06 | 6.78 | 5.87 | 5.30 |
| SR (%) | 46.9 | 54.4 | 60.0 | 60.0 | 63.1 |

Reading the table above: E_pos / E_head are pooled over the tasks' episodes, by the start distance of the
base to the MAP; SR is pooled over all episodes with its 95 % Wilson interval. With 40 trials per task the
intervals of neighbouring variants overlap in the report too.
""",
    },
    "mapbench_ablations": {
        "episodes": 100,
        "intro": """\
# MAP navigation ablations of UniWAM-Base: velocity actions, causal mask, auxiliary targets, learnable tokens

The report's *Ablations of UniWAM-Base on MAP-Bench* (velocity actions (v, w), w/o causal mask, w/o target box,
w/o image-plane MAP, w/o both) and the learnable-token table (0 / 4 / 8 per bank). Every arm is UniWAM-Base
with one change, trained on the same data (the MAP-Bench training split of our MAP-Data build plus the
mobile-manipulation demos) with the same budget.

**Evaluation split.** MAP-Bench is built with `uniwam-sim bench build` (`uniwam_sim.mapdata.bench`): held-out
benchmark targets, SE(2) pose clusters, each cluster entirely in the train or the eval split. Training uses
only the train split; the eval split is held out. Closed-loop scoring runs the `map-nav` task (the only
closed-loop navigation evaluator in the sim: seeded procedural rooms, starts in the short / mid / long ranges,
the stop rule), from the same seeded starts for every arm. E_pos (cm) and E_head (deg) by range and Overall
(the mean of the ranges present), as in the report's MAP-Bench tables.

**Settings.** `tiny` (default, CI): tiny preset, 30 steps, three arms and the two reference rows, two
episodes each — numbers mean nothing. `full`: small preset on a GPU, all nine arms, `EPISODES` (default 100)
closed-loop episodes per arm.
""",
        "study": '''\
if SETTING == "tiny":
    scale = {tiny} | dict(episodes=2, tasks=("map-nav",))
    arms = [
        Arm("UniWAM-Base"),
        Arm("velocity actions (v, w)", ["velocity_actions"]),
        Arm("w/o causal mask", ["no_causal_mask"]),
        Arm.zero(),
        Arm.expert(),
    ]
else:
    scale = {full} | dict(episodes=EPISODES, tasks=("map-nav",))
    arms = [
        Arm("UniWAM-Base"),
        Arm("velocity actions (v, w)", ["velocity_actions"]),
        Arm("w/o causal mask", ["no_causal_mask"]),
        Arm("w/o target box", ["no_bbox"]),
        Arm("w/o image-plane MAP", ["no_map"]),
        Arm("w/o both auxiliary targets", ["no_bbox_no_map"]),
        Arm("learnable tokens 0", ["learnable_0"]),
        Arm("learnable tokens 4 (default)", ["learnable_4"]),
        Arm("learnable tokens 8", ["learnable_8"]),
        Arm.zero(),
        Arm.expert(),
    ]
study = Study("mapbench_ablations", arms=arms, data=(data["bench_train"], *data["demos_npz"]), seed=0,
              setting=SETTING, **scale)
print(f"{{len(arms)}} arms, preset {{study.preset}}, {{study.steps}} steps, {{study.episodes}} episodes on {{study.tasks}}")
''',
        "show": "ex.show(results)",
        "paper": """\
For comparison, the report's MAP-Bench ablations (E_pos in cm, E_head in degrees; Wan2.2-5B backbone, 40,000
steps on 16 H200 — not reproducible here):

| Variant | E_pos Short | Mid | Long | Overall | E_head Short | Mid | Long | Overall |
|---|---|---|---|---|---|---|---|---|
| UniWAM-Base | 7.71 | 8.85 | 21.0 | 12.5 | 2.37 | 3.06 | 4.29 | 3.24 |
| Velocity actions (v, w) | 8.30 | 9.57 | 30.9 | 16.3 | 3.03 | 3.29 | 6.19 | 4.17 |
| w/o causal mask | 8.83 | 10.1 | 29.0 | 16.0 | 3.21 | 3.50 | 5.49 | 4.07 |
| w/o target box | 7.74 | 9.29 | 29.5 | 15.5 | 2.43 | 3.02 | 5.14 | 3.53 |
| w/o image-plane MAP | 8.05 | 8.40 | 22.5 | 13.0 | 2.63 | 2.82 | 4.72 | 3.39 |
| w/o both auxiliary targets | 9.31 | 11.6 | 29.1 | 16.7 | 4.45 | 4.91 | 6.76 | 5.37 |

The learnable-token counts (0 / 4 / 8) are reported on real robots: MAP Navigation 16.2 / 15.1 / 14.8 cm and
5.38 / 4.91 / 5.02 deg. The stand-still row gives the start distance (what not moving scores) and the scripted
expert the sim's ceiling.
""",
    },
    "data_scaling": {
        "episodes": 100,
        "intro": """\
# Scaling with MAP-Data: 0 / 25 / 50 / 100 % of the MAP-Data targets at a fixed budget

The report's *Scaling with MAP-Data* table: UniWAM trained on the MAP-Bench training split plus a random
subset of the MAP-Data targets outside the benchmark, with the mixture ratio and the number of steps fixed,
so every run with MAP-Data sees the same number of MAP-Data samples and the runs differ only in how many
distinct targets these come from. 0 % is UniWAM-Base.

Here the subset is `uniwam_policy.experiments.select_fraction`: MAP-Data targets (all episodes of a target
together) ranked by a seeded hash, the first `round(f * n)` kept, so the 25 % subset lies inside the 50 % one.
As in the report, MAP-Data and the task data are drawn 7:3 (`Study(mixture=(3, 7))`): each data directory is
one sampler source, and the source weights (`uniwam-sim train --data DIR:WEIGHT`) give the task data (the
MAP-Bench split and the demos) 3 in total and the MAP-Data subset 7, whatever the fraction, so the mixture and
the steps and batch size do not depend on it (0 % has no MAP-Data to mix and trains on the task data alone).
Closed-loop scoring on the `map-nav` task from the same seeded starts for every arm, by range.

**Settings.** `tiny` (default, CI): tiny preset, 30 steps, fractions 0 / 50 / 100 % of the four non-benchmark
targets of the tiny MAP-Data, two episodes each — numbers mean nothing. `full`: small preset on a GPU, all
four fractions, `EPISODES` (default 100) closed-loop episodes per arm.
""",
        "study": '''\
fractions = [0.0, 0.5, 1.0] if SETTING == "tiny" else [0.0, 0.25, 0.5, 1.0]
names = {{0.0: "0% (UniWAM-Base)", 1.0: "100% (UniWAM-Scaled)"}}
arms = [Arm(names.get(f, f"{{100 * f:.0f}}%"), mapdata_fraction=f) for f in fractions] + [Arm.zero(), Arm.expert()]
if SETTING == "tiny":
    scale = {tiny} | dict(episodes=2, tasks=("map-nav",))
else:
    scale = {full} | dict(episodes=EPISODES, tasks=("map-nav",))
study = Study("data_scaling", arms=arms, data=(data["bench_train"], *data["demos_npz"]), mapdata=(data["mapdata_rest"],),
              mixture=(3, 7), seed=0, setting=SETTING, **scale)
print(f"{{len(arms)}} arms, preset {{study.preset}}, {{study.steps}} steps, {{study.episodes}} episodes on {{study.tasks}}")
''',
        "show": 'ex.show(results, x="fraction")',
        "paper": """\
For comparison, the report's numbers (MAP-Bench, E_pos in cm, E_head in degrees; 7:3 mixture, 40,000 steps on
16 H200 — not reproducible here):

| Model | MAP-Data targets | E_pos Short | Mid | Long | Overall | E_head Overall |
|---|---|---|---|---|---|---|
| UniWAM-Base | 0% | 7.71 | 8.85 | 21.0 | 12.5 | 3.24 |
| UniWAM | 25% | 7.63 | 8.52 | 18.1 | 11.4 | 2.81 |
| UniWAM | 50% | 7.52 | 8.03 | 15.3 | 10.3 | 2.43 |
| UniWAM-Scaled | 100% | 7.48 | 7.86 | 14.2 | 9.85 | 2.30 |

The MAP-Data column of the table above gives the share and the number of targets each arm drew from.
""",
    },
}


def build(name: str) -> nbformat.NotebookNode:
    spec = NOTEBOOKS[name]
    nb = nbformat.v4.new_notebook()
    nb.metadata = {
        "kernelspec": {"display_name": "Python 3", "language": "python", "name": "python3"},
        "language_info": {"name": "python"},
    }
    cells = [
        nbformat.v4.new_markdown_cell(spec["intro"]),
        nbformat.v4.new_code_cell(PARAMS.format(episodes=spec["episodes"]), metadata={"tags": ["parameters"]}),
        nbformat.v4.new_code_cell(SETUP.format(name=name, episodes=spec["episodes"])),
        nbformat.v4.new_code_cell(spec["study"].format(tiny=TINY, full=FULL)),
        nbformat.v4.new_code_cell(RUN),
        nbformat.v4.new_code_cell(spec["show"]),
        nbformat.v4.new_markdown_cell(spec["paper"]),
    ]
    for i, c in enumerate(cells):
        c["id"] = f"{name.replace('_', '-')}-{i}"  # stable ids: the files diff cleanly
        c["source"] = c["source"].rstrip("\n")
    nb.cells = cells
    return nb


def render(name: str) -> str:
    return nbformat.writes(build(name)) + "\n"


def execute(name: str, setting: str, out: Path | None = None, timeout: float | None = None) -> Path:
    """Run notebook ``name`` headless (nbclient, python3 kernel) with ``UNIWAM_NB_SETTING=setting``
    and write the executed copy, outputs included, to ``out`` (default
    ``runs/notebooks/<name>-<setting>.ipynb``); returns its path."""
    import os

    from nbclient import NotebookClient

    os.environ["UNIWAM_NB_SETTING"] = setting
    nb = nbformat.read(HERE / f"{name}.ipynb", as_version=4)
    NotebookClient(nb, timeout=timeout, kernel_name="python3", resources={"metadata": {"path": str(HERE)}}).execute()
    out = Path(out) if out else HERE.parent / "runs" / "notebooks" / f"{name}-{setting}.ipynb"
    out.parent.mkdir(parents=True, exist_ok=True)
    nbformat.write(nb, out)
    print(f"executed {name} ({setting}) -> {out}")
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--check", action="store_true", help="exit 1 if a notebook on disk differs from this script")
    p.add_argument("--execute", nargs="+", metavar="NAME", choices=[*NOTEBOOKS, "all"],
                   help="run these notebooks headless (no timeout) and keep the executed copies under runs/notebooks/")
    p.add_argument("--setting", choices=("tiny", "full"), default="tiny", help="with --execute (default tiny)")
    args = p.parse_args(argv)
    if args.execute:
        for name in (list(NOTEBOOKS) if "all" in args.execute else args.execute):
            execute(name, args.setting)
        return 0
    stale = []
    for name in NOTEBOOKS:
        path = HERE / f"{name}.ipynb"
        text = render(name)
        if args.check:
            if not path.is_file() or path.read_text() != text:
                stale.append(path.name)
        else:
            nbformat.validate(build(name))
            path.write_text(text)
            print(f"wrote {path}")
    if stale:
        print(f"out of date (run .venv/bin/python notebooks/_build.py): {', '.join(stale)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
