"""Closed-loop evaluation end to end: expert, stand-still baseline, outputs, CLI, recording."""

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from uniwam_sim.cli import main
from uniwam_sim.errors import UniwamError
from uniwam_sim.evaluate import EvalConfig, evaluate
from uniwam_sim.policies import resolve
from uniwam_sim.recording import read_episode


@pytest.fixture(scope="module")
def expert_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("expert")
    return out, evaluate(EvalConfig(policy="expert", episodes=2, seed=3, record=True), out, progress=False)


def test_expert_reaches_the_map(expert_run):
    _, res = expert_run
    s = res["summary"]
    assert s["E_pos_cm"]["overall"] < 3.0 and s["E_head_deg"]["overall"] < 2.0
    for ep in res["episodes"]:
        assert ep["stop_reason"] == "stop_rule"
        assert ep["steps"] <= ep["max_steps"]
        assert ep["E_pos_cm"] == pytest.approx(100 * math.hypot(ep["final_pose"][0] - ep["map"][0],
                                                                ep["final_pose"][1] - ep["map"][1]))


def test_outputs_are_written(expert_run):
    out, res = expert_run
    saved = json.loads((out / "results.json").read_text())
    assert saved["summary"] == res["summary"]
    ep = saved["episodes"][0]
    for key in ("seed", "start_distance_m", "range", "E_pos_cm", "E_head_deg", "stop_reason", "steps"):
        assert key in ep
    assert set(saved["summary"]["E_pos_cm"]) == {"short", "mid", "long", "overall"}
    md = (out / "results.md").read_text()
    assert "| Policy | Short E_pos" in md and "| expert |" in md
    # CPU scores depend on the CPU's SIMD level: the machine is saved and named in the summary
    from uniwam_sim.machine import cpu_simd

    assert saved["machine"]["cpu_simd"] == cpu_simd() and saved["machine"]["mujoco"]
    assert f"({cpu_simd()})" in md
    png = cv2.imread(str(out / "trajectories.png"))
    assert png is not None and png.shape[0] > 100 and png.std() > 10
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(out / "episode_0000_nav.mp4"))
    meta = next(reader)
    frames = sum(1 for _ in reader)
    assert meta["size"] == (384, 320)
    assert frames == res["episodes"][0]["steps"] + 1  # the reset frame plus one per tick
    assert not list(out.glob("*.tmp*"))


def test_record_writes_one_mcap_per_episode(expert_run):
    out, res = expert_run
    files = sorted((out / "episodes").glob("*.mcap"))
    assert len(files) == len(res["episodes"])
    ep = read_episode(files[0], decode_images=True)
    topics = ep["topics"]
    steps = res["episodes"][0]["steps"]
    for role in ("nav", "manip", "wrist_left", "wrist_right"):
        frames = topics[f"/camera/{role}/image"]
        assert len(frames) == steps + 1
        assert frames[0][1]["image"].shape == (320, 384, 3)
    assert len(topics["/action"]) == res["episodes"][0]["chunks"]
    assert len(topics["/tf"]) == 5 * (steps + 1)  # world->base and base->camera per tick
    labels = topics["/labels"]
    assert labels[-1][1]["pos_error_m"] == pytest.approx(res["episodes"][0]["pos_error_m"], abs=1e-6)
    times = [t for t, _ in topics["/camera/nav/image"]]
    assert np.allclose(np.diff(times), 1e9 / 15, atol=1)


def test_stand_still_scores_its_true_distance(tmp_path):
    res = evaluate(EvalConfig(policy="zero", episodes=3, seed=3, video_episodes=()), tmp_path, progress=False)
    for ep in res["episodes"]:
        assert ep["stop_reason"] == "stop_rule" and ep["chunks"] == 2  # the third chunk is not executed
        assert ep["E_pos_cm"] == pytest.approx(100 * ep["start_distance_m"], abs=0.1)
    assert res["summary"]["E_pos_cm"]["overall"] > 50


def test_a_recorded_config_replays_the_same_episodes_with_overrides(tmp_path):
    """``EvalConfig.replay`` rebuilds a results.json's run (how the benchmarks rescore a
    committed cell): same starts and scores; overrides replace only what they name."""
    kw = dict(policy="zero", episodes=2, seed=11, env_kwargs={"observe_images": False})
    first = evaluate(EvalConfig(workers=2, **kw), tmp_path / "a", progress=False)
    recorded = json.loads((tmp_path / "a" / "results.json").read_text())["config"]
    cfg = EvalConfig.replay(recorded, workers=1)
    assert (cfg.workers, cfg.video_episodes, cfg.env_kwargs) == (1, (), {"observe_images": False})
    again = evaluate(cfg, tmp_path / "b", progress=False)
    assert [e["initial_config"] for e in again["episodes"]] == [e["initial_config"] for e in first["episodes"]]
    assert [e["E_pos_cm"] for e in again["episodes"]] == [e["E_pos_cm"] for e in first["episodes"]]
    assert EvalConfig.replay(recorded, policy="expert").policy == "expert"


def test_policies_without_images_get_no_camera_observations(tmp_path):
    from uniwam_sim.registry import make

    env = make("map-nav", "cobot_magic", seed=3, observe_images=False)
    obs, _ = env.reset(seed=3)
    assert obs["images"] == {} and len(env.observation_space["images"].spaces) == 0
    assert env.render().shape == (320, 384, 3)  # render() (videos, recorders) still renders
    env.close()
    with pytest.raises(ValueError, match="observe_images must be True or False"):
        make("map-nav", "cobot_magic", observe_images="no")
    # the stand-still episodes do not depend on whether the cameras were rendered
    kw = dict(policy="zero", episodes=2, seed=3, video_episodes=())
    skip = evaluate(EvalConfig(**kw), tmp_path / "skip", progress=False)
    full = evaluate(EvalConfig(env_kwargs={"observe_images": True}, **kw), tmp_path / "full", progress=False)
    for a, b in zip(skip["episodes"], full["episodes"], strict=True):
        assert a["trajectory"] == b["trajectory"] and a["E_pos_cm"] == b["E_pos_cm"]


def test_parallel_equals_serial(tmp_path):
    kw = dict(policy="expert", episodes=2, seed=11, video_episodes=())
    serial = evaluate(EvalConfig(workers=1, **kw), tmp_path / "s", progress=False)
    parallel = evaluate(EvalConfig(workers=2, **kw), tmp_path / "p", progress=False)
    strip = lambda r: [{k: v for k, v in e.items() if k not in ("wall_s", "infer_s")} for e in r["episodes"]]  # noqa: E731
    assert strip(serial) == strip(parallel)


def test_interrupted_evaluation_resumes_from_saved_episodes(tmp_path, monkeypatch):
    import uniwam_sim.evaluate as ev

    kw = dict(policy="zero", episodes=3, seed=7, video_episodes=())
    whole = evaluate(EvalConfig(**kw), tmp_path / "whole", progress=False)
    assert not (tmp_path / "whole" / "partial").exists()  # the records live in results.json
    ran, real_run = [], ev._worker_run

    def run_then_die(job):
        if job[0] == 2:
            raise KeyboardInterrupt  # a killed job, after two finished episodes
        ran.append(job[0])
        return real_run(job)

    monkeypatch.setattr(ev, "_worker_run", run_then_die)
    with pytest.raises(KeyboardInterrupt):
        evaluate(EvalConfig(**kw), tmp_path / "cut", progress=False)
    assert ran == [0, 1] and len(list((tmp_path / "cut" / "partial").glob("*/*.json"))) == 2
    assert not (tmp_path / "cut" / "results.json").exists()
    ran.clear()
    monkeypatch.setattr(ev, "_worker_run", lambda job: ran.append(job[0]) or real_run(job))
    # another seed decides other episodes: nothing saved is reused (and the saved files stay)
    other = evaluate(EvalConfig(**(kw | {"episodes": 1, "seed": 8})), tmp_path / "cut", progress=False)
    assert ran == [0] and "resumed_episodes" not in other
    ran.clear()
    resumed = evaluate(EvalConfig(**kw), tmp_path / "cut", progress=False)
    assert ran == [2] and resumed["resumed_episodes"] == 2
    strip = lambda r: [{k: v for k, v in e.items() if k not in ("wall_s", "infer_s")} for e in r["episodes"]]  # noqa: E731
    assert strip(resumed) == strip(whole) and resumed["summary"] == whole["summary"]
    assert json.loads((tmp_path / "cut" / "results.json").read_text())["episodes"] == resumed["episodes"]
    assert not (tmp_path / "cut" / "partial").exists()


def test_replayed_initial_configs_give_the_same_episodes(tmp_path):
    first = evaluate(EvalConfig(policy="zero", episodes=2, seed=5, video_episodes=()), tmp_path / "a", progress=False)
    inits = [e["initial_config"] for e in first["episodes"]]
    again = evaluate(EvalConfig(policy="zero", episodes=2, seed=99, video_episodes=()), tmp_path / "b", progress=False,
                     initial_configs=inits)
    for a, b in zip(first["episodes"], again["episodes"], strict=True):
        assert a["initial_config"] == b["initial_config"] and a["E_pos_cm"] == pytest.approx(b["E_pos_cm"])


def test_cli_rejects_unknown_policy_listing_valid_forms(capsys):
    assert main(["eval", "--policy", "no-such-policy", "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert "no-such-policy" in err and "'expert', 'zero'" in err and "ws://host:port" in err


def test_cli_tasks_json(capsys):
    assert main(["tasks", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert {"id": "map-nav", "embodiment": "cobot_magic", "category": "map_navigation"} in rows


@pytest.mark.slow
def test_expert_30_seeded_episodes_within_3cm_2deg(tmp_path):
    res = evaluate(EvalConfig(policy="expert", episodes=30, seed=0, video_episodes=()), tmp_path, progress=False)
    s = res["summary"]
    assert all(s["counts"][r] > 0 for r in ("short", "mid", "long"))
    assert s["E_pos_cm"]["overall"] < 3.0, s
    assert s["E_head_deg"]["overall"] < 2.0, s


def test_ray_run_equals_serial(tmp_path):
    ray = pytest.importorskip("ray")
    kw = dict(policy="expert", episodes=2, seed=11, video_episodes=())
    serial = evaluate(EvalConfig(workers=1, **kw), tmp_path / "s", progress=False)
    try:
        on_ray = evaluate(EvalConfig(workers=2, ray="local", **kw), tmp_path / "r", progress=False)
    finally:
        ray.shutdown()
    strip = lambda r: [{k: v for k, v in e.items() if k not in ("wall_s", "infer_s")} for e in r["episodes"]]  # noqa: E731
    assert strip(serial) == strip(on_ray)


@pytest.mark.parametrize("task", ["single-tray", "mm-sort-cubes"])
def test_eval_scores_manipulation_tasks_with_success_rates(tmp_path, task):
    res = evaluate(EvalConfig(task=task, embodiment=None or ("agilex_single_arm" if task == "single-tray" else "cobot_magic"),
                              policy="expert", episodes=1, seed=0, video_episodes=()), tmp_path, progress=False)
    ep = res["episodes"][0]
    assert ep["stop_reason"] == "success" and ep["success"] is True
    s = res["summary"]["success"]
    assert s["n"] == 1 and s["rate"] == 1.0 and s["ci95"][1] == 1.0
    if task.startswith("mm-"):  # mobile manipulation: E_pos / E_head where the base stopped
        assert ep["range"] in ("short", "mid", "long") and ep["E_pos_cm"] < 5
        assert res["summary"]["E_pos_cm"]["overall"] == pytest.approx(ep["E_pos_cm"])
    else:
        assert ep["range"] is None and res["summary"]["E_pos_cm"]["overall"] is None
    assert "| expert |" in (tmp_path / "results.md").read_text()


def test_cpu_policy_runs_one_torch_thread_whatever_the_core_count(tmp_path, monkeypatch):
    # scores depend on the thread count (float reduction order, amplified by the closed loop):
    # it must not follow the machine's cores or the worker count
    import torch

    import uniwam_sim.evaluate as ev

    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setattr(ev.os, "cpu_count", lambda: 16)
    before = torch.get_num_threads()
    try:
        for workers in (1, 2):
            torch.set_num_threads(2)
            ev._limit_cpu_threads(EvalConfig(policy="zero", workers=workers, device="cpu"))
            assert torch.get_num_threads() == 1
        res = evaluate(EvalConfig(policy="zero", episodes=1, seed=5, video_episodes=()), tmp_path, progress=False)
        assert res["torch_threads"] == 1  # recorded with the scores
        monkeypatch.setenv("OMP_NUM_THREADS", "2")  # the user's choice is left alone
        torch.set_num_threads(2)
        ev._limit_cpu_threads(EvalConfig(policy="zero", device="cpu"))
        assert torch.get_num_threads() == 2
        assert ev.cpu_torch_threads(EvalConfig(policy="zero", device="cpu")) == 2
    finally:
        torch.set_num_threads(before)


SHIPPED = str(Path(__file__).resolve().parents[1] / "checkpoints" / "uniwam-small-mapnav")


def test_policy_mode_is_checked_before_any_work(capsys):
    # the CUDA-graph samplers need a GPU and a checkpoint; each misuse names what is valid
    with pytest.raises(ValueError, match="needs a CUDA device"):
        EvalConfig(policy=SHIPPED, policy_mode="cudagraph", device="cpu")
    with pytest.raises(ValueError, match="checkpoint policies only; policy 'zero'"):
        EvalConfig(policy="zero", policy_mode="cudagraph", device="cuda")
    assert EvalConfig(policy=SHIPPED, policy_mode="cudagraph", device="cuda").policy_mode == "cudagraph"
    assert EvalConfig(policy=SHIPPED, policy_mode="compilefull").policy_mode == "compilefull"  # CPU's compiled mode
    with pytest.raises(UniwamError, match="checkpoint policies only"):
        resolve("expert", mode="cudagraph")
    with pytest.raises(ValueError, match=r"sampler mode must be one of \('eager', 'compile', 'cudagraph'"):
        resolve(SHIPPED, mode="cudagraf")
    # the CLI fails fast on a bad mode name, before it spawns a worker
    assert main(["eval", "--policy", SHIPPED, "--policy-mode", "cudagraf", "--episodes", "1"]) == 2
    assert "cudagraf" in capsys.readouterr().err


def test_policy_mode_reaches_the_checkpoint_sampler():
    pol = resolve(SHIPPED, mode="compile")  # builds on CPU; torch.compile only runs at the first call
    assert pol.sampler.mode == "compile"
    assert resolve(SHIPPED).sampler.mode == "eager"


def test_a_non_eager_policy_mode_never_resumes_eager_episodes(tmp_path):
    from uniwam_sim.evaluate import _Resume

    eager = _Resume(EvalConfig(policy=SHIPPED), tmp_path)
    compiled = _Resume(EvalConfig(policy=SHIPPED, policy_mode="compilefull"), tmp_path)
    assert eager.dir != compiled.dir
    assert _Resume(EvalConfig(policy=SHIPPED, policy_mode="eager"), tmp_path).dir == eager.dir


def test_a_policy_that_cannot_reconnect_at_reset_fails_that_episode_only():
    """A remote policy reconnects in reset(); a server down at that moment ends that episode
    with its reason (the evaluation goes on), as a failure inside infer() does."""
    import uniwam_sim
    from uniwam_sim.evaluate import run_episode

    class Unreachable:
        metadata = {"name": "unreachable", "interface": "pose"}

        def reset(self):
            raise ConnectionError("cannot reach policy server ws://127.0.0.1:9")

        def infer(self, obs):  # never reached
            raise AssertionError("infer after a failed reset")

    env = uniwam_sim.make("map-nav", embodiment="cobot_magic", seed=0, observe_images=False)
    try:
        rec = run_episode(env, Unreachable(), 0, 0)
    finally:
        env.close()
    assert rec["stop_reason"].startswith("policy_error: ConnectionError: cannot reach") and rec["chunks"] == 0


def test_an_episode_that_raises_leaves_no_video_and_a_finished_one_a_playable_mp4(tmp_path):
    """A failed episode's MP4 is abandoned (its .tmp.mp4 deleted, no final name); a finished
    one is renamed to its final name and plays back every frame."""
    import imageio_ffmpeg

    import uniwam_sim.evaluate as ev
    from uniwam_sim.policies import ZeroPolicy

    class DiesOnSecondChunk(ZeroPolicy):
        calls = 0

        def infer(self, obs):
            self.calls += 1
            if self.calls == 2:
                raise RuntimeError("policy crashed mid-episode")
            return super().infer(obs)

    cfg = EvalConfig(policy="zero", episodes=1, seed=3, video_episodes=(0,))
    mp4 = tmp_path / "episode_0000_nav.mp4"
    policy = DiesOnSecondChunk()
    ev._WORKER.update(cfg=cfg, policy=policy, env=ev._make_env(cfg, policy))
    try:
        with pytest.raises(RuntimeError, match="crashed mid-episode"):
            ev._worker_run((0, str(tmp_path), None))
        assert policy.calls == 2 and ev._WORKER["env"].ticks > 0  # frames were written before the crash
        assert list(tmp_path.iterdir()) == []  # neither the final name nor the .tmp.mp4
        assert ev._WORKER["env"].tick_hooks == []
        ev._WORKER["policy"] = ZeroPolicy()
        rec = ev._worker_run((0, str(tmp_path), None))
    finally:
        ev._WORKER["env"].close()
        ev._WORKER.clear()
    assert [p.name for p in tmp_path.iterdir()] == [mp4.name]
    reader = imageio_ffmpeg.read_frames(str(mp4))
    assert next(reader)["size"] == (384, 320)
    assert sum(1 for _ in reader) == rec["steps"] + 1  # the reset frame plus one per tick


def test_videos_without_imageio_ffmpeg_fail_before_any_episode(tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # what `import` sees where it is not installed
    out = tmp_path / "run"
    with pytest.raises(UniwamError, match=r"imageio-ffmpeg.*--videos 0"):
        evaluate(EvalConfig(policy="zero", episodes=2, video_episodes=(0,)), out, progress=False)
    assert not out.exists()  # nothing started, nothing half-written
    res = evaluate(EvalConfig(policy="zero", episodes=1, video_episodes=()), out, progress=False)
    assert len(res["episodes"]) == 1  # without videos the same run goes ahead
