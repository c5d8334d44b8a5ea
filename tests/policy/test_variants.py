"""Architecture variants and ablations (uniwam_policy.variants): each trains a step, round-trips a
checkpoint and runs closed-loop inference; behavioural checks of what each one changes."""

import json
import math
import os

import numpy as np
import pytest
import torch
from _inputs import model_inputs
from uniwam_policy import load_policy
from uniwam_policy.checkpoint import load_checkpoint, save_checkpoint
from uniwam_policy.config import ModelConfig, UniWAMConfig, get_preset
from uniwam_policy.data import (
    InMemorySource,
    collate,
    compute_norm_stats,
    eef_change_frame,
    make_window,
    synthetic_episodes,
    window_targets,
)
from uniwam_policy.flow import euler_sample
from uniwam_policy.model import UniWAM, action_layout
from uniwam_policy.objective import training_losses
from uniwam_policy.sampler import StreamSampler
from uniwam_policy.tokenizer import build_tokenizer
from uniwam_policy.variants import ABLATIONS, DESCRIPTIONS, NAMES, VARIANTS, apply, describe

LOSS_KEYS = ("loss", "video", "nav_act", "nav_aux", "manip_act", "manip_aux")


@pytest.fixture(scope="module")
def episodes():
    return synthetic_episodes(2, 2, 24, seed=0, hw=get_preset("tiny").tokenizer.canvas_hw)


@pytest.fixture(scope="module")
def tokenizer():
    torch.manual_seed(0)
    return build_tokenizer(get_preset("tiny").tokenizer).eval()


@pytest.fixture(scope="module")
def obs():
    o = get_preset("tiny").fake_obs(seed=1)
    from uniwam_policy.data import _SYNTH_T_BASE_CAM

    return {**o, "T_base_cam": _SYNTH_T_BASE_CAM.copy()}


def _model(name):
    torch.manual_seed(0)
    return UniWAM(apply(get_preset("tiny"), name)).eval()


@pytest.mark.parametrize("name", NAMES)
def test_variant_trains_round_trips_and_infers(name, episodes, tokenizer, obs, tmp_path):
    cfg = apply(get_preset("tiny"), name)
    assert cfg.name == f"tiny+{name}" and describe(name)
    src = InMemorySource(episodes)
    stats = compute_norm_stats([src], cfg, max_windows=40)
    lay = action_layout(cfg)
    assert stats.q01["nav"].shape == (lay.dim("nav"),)
    wins = StreamSampler([src], cfg).sample(np.random.default_rng(0), 2)
    wins += [make_window(episodes[0], 3, cfg), make_window(episodes[2], 5, cfg)]  # both streams
    batch = collate(wins, cfg, stats)
    torch.manual_seed(0)
    model = UniWAM(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    losses = training_losses(model, tokenizer, batch, cfg, torch.Generator().manual_seed(0))
    for k in LOSS_KEYS:
        assert torch.isfinite(losses[k]), (k, losses[k])
    assert losses["nav_act"] > 0 and losses["manip_act"] > 0 and losses["video"] > 0
    losses["loss"].backward()
    opt.step()
    save_checkpoint(str(tmp_path), model, tokenizer, cfg, stats, {"step": 1, "variants": [name]})
    m2, _, cfg2, _, _ = load_checkpoint(str(tmp_path))
    assert cfg2 == cfg
    for k, v in model.state_dict().items():
        assert torch.equal(v, m2.state_dict()[k]), k
    pol = load_policy(str(tmp_path))
    H = cfg.model.horizon
    velocity = name == "velocity_actions"
    assert pol.metadata["interface"] == ("velocity" if velocity else "pose")
    out = pol.infer(obs)
    assert out["nav"].shape == (H, 2 if velocity else 3) and out["nav"].dtype == np.float32
    assert out["manip"].shape == (H, 20) and np.isfinite(out["manip"]).all()
    aux = set(out["aux"])
    assert ("nav_bbox" in aux) == cfg.model.nav_aux_bbox
    assert ("nav_map_uv" in aux) == cfg.model.nav_aux_map
    assert {"manip_tracks", "manip_vis"} <= aux
    for arm in range(2):  # rotations stay orthonormal (also after a base -> camera change)
        r = out["manip"][:, 10 * arm + 3: 10 * arm + 9]
        np.testing.assert_allclose(np.linalg.norm(r[:, :3], axis=1), 1, atol=1e-5)
        np.testing.assert_allclose((r[:, :3] * r[:, 3:]).sum(1), 0, atol=1e-5)
    # a committed prefix of the variant's width is re-imposed
    pre = {"nav": out["nav"][:2], "manip": out["manip"][:2]}
    o2 = pol.infer({**obs, "prefix": pre})
    np.testing.assert_allclose(o2["nav"][:2], pre["nav"], atol=1e-4)
    np.testing.assert_allclose(o2["manip"][:2], pre["manip"], atol=1e-4)


def test_every_name_is_described_and_arch_is_validated():
    assert set(DESCRIPTIONS) == set(NAMES) == set(VARIANTS) | set(ABLATIONS)
    assert all(len(d) > 20 for d in DESCRIPTIONS.values())
    with pytest.raises(ValueError, match="'mixed', 'unified', 'separate', 'concat'"):
        ModelConfig(arch="fused")
    with pytest.raises(ValueError, match="nav_action"):
        ModelConfig(nav_action="twist")
    with pytest.raises(ValueError, match="manip_frame"):
        ModelConfig(manip_frame="world")
    with pytest.raises(ValueError, match="unknown variant"):
        apply(get_preset("tiny"), "e_hybrid")
    d = get_preset("small")
    assert apply(d, "d_mixed_independent").model == d.model  # the default is UniWAM itself


def test_config_written_before_the_new_fields_still_loads(tmp_path):
    cfg = get_preset("tiny")
    torch.manual_seed(0)
    src = InMemorySource(synthetic_episodes(1, 1, 12, seed=0, hw=cfg.tokenizer.canvas_hw))
    save_checkpoint(str(tmp_path), UniWAM(cfg), build_tokenizer(cfg.tokenizer), cfg,
                    compute_norm_stats([src], cfg), {"step": 0})
    p = os.path.join(tmp_path, "config.json")
    d = json.load(open(p))
    for k in ("arch", "nav_action", "nav_aux_bbox", "nav_aux_map", "manip_frame"):
        del d["model"][k]
    json.dump(d, open(p, "w"))
    _, _, cfg2, _, _ = load_checkpoint(str(tmp_path))
    assert cfg2 == cfg and UniWAMConfig.from_dict(d).model.arch == "mixed"


@torch.no_grad()
def test_concat_streams_attend_to_each_other_mixed_rows_do_not():
    counts = {"manip": 1, "nav": 1}
    # c_concat: the nav part of a row reads the manip part of the same row (step-causally)
    m = _model("c_concat")
    inp = model_inputs(m.cfg, counts)
    lay, o = m.layout, m.layout.dim("nav")
    _, ref = m(**inp)
    j = 5
    pert = dict(inp, actions={s: v.clone() for s, v in inp["actions"].items()})
    pert["actions"]["nav"][:, j:, o:] += 3.0  # manip tokens of steps >= j of the nav row
    _, out = m(**pert)
    nav_ref, nav_out = lay.from_row("nav", ref["nav"]), lay.from_row("nav", out["nav"])
    assert (nav_out[:, j:] - nav_ref[:, j:]).abs().max() > 1e-4
    torch.testing.assert_close(nav_out[:, :j], nav_ref[:, :j], atol=1e-6, rtol=0)  # causal
    torch.testing.assert_close(out["manip"], ref["manip"], atol=1e-6, rtol=0)  # other row
    # d (mixed): changing the manip inputs leaves every nav output unchanged
    m = _model("d_mixed_independent")
    inp = model_inputs(m.cfg, counts)
    _, ref = m(**inp)
    pert = dict(inp, actions={"nav": inp["actions"]["nav"], "manip": inp["actions"]["manip"] + 3})
    _, out = m(**pert)
    torch.testing.assert_close(out["nav"], ref["nav"], atol=1e-6, rtol=0)
    assert (out["manip"] - ref["manip"]).abs().max() > 1e-4


def test_separate_nav_only_batch_gives_no_gradient_to_the_manip_action_dit(tokenizer):
    cfg = apply(get_preset("tiny"), "b_separate")
    torch.manual_seed(0)
    m = UniWAM(cfg)
    assert m.param_counts()["action_dits"] == 2
    out = training_losses(m, tokenizer, cfg.fake_batch(b_nav=3, b_manip=0), cfg,
                          torch.Generator().manual_seed(0))
    assert out["manip_act"].item() == 0.0 and out["nav_act"].item() > 0
    out["loss"].backward()
    manip = [*(p for layer in m.layers for p in layer.action["manip"].parameters()),
             *m.action_time["manip"].parameters(), m.action_pos["manip"],
             m.action_out_mod["manip"], *m.action_enc["manip"].parameters(),
             *m.action_head["manip"].parameters(), m.learn_action["manip"]]
    for p in manip:
        assert p.grad is None or float(p.grad.abs().max()) == 0.0
    nav = [p for layer in m.layers for p in layer.action["nav"].parameters()]
    assert sum(float(p.grad.abs().sum()) for p in nav if p.grad is not None) > 0
    for layer in m.layers:  # separate weights, not shared ones
        assert layer.action["nav"].qkv.weight is not layer.action["manip"].qkv.weight


def test_unified_has_one_action_expert_and_joint_tokens(tokenizer):
    m = _model("a_unified")
    assert len(m.action_enc) == len(m.action_head) == len(m.learn_action) == 1
    assert m.param_counts()["action_dits"] == 1
    assert not isinstance(m.layers[0].action, torch.nn.ModuleDict)
    lay = m.layout
    assert lay.row_dim("nav") == lay.row_dim("manip") == 3 + 6 + 20 + 6
    assert m.action_enc["unified"].in_features == 35
    # a nav row's manip dims (and a manip row's nav dims) are masked out of the loss: with only
    # nav rows, the manip groups are exactly 0 though the head predicts all 35 dims
    out = training_losses(m.train(), tokenizer, m.cfg.fake_batch(b_nav=2, b_manip=0), m.cfg,
                          torch.Generator().manual_seed(0))
    assert out["manip_act"].item() == 0.0 and out["manip_aux"].item() == 0.0
    assert out["nav_act"].item() > 0


@pytest.mark.parametrize("name", ["a_unified", "b_separate", "c_concat"])
@torch.no_grad()
def test_cached_inference_equals_uncached(name):
    m = _model(name)
    inp = model_inputs(m.cfg, {"manip": 2, "nav": 1}, seed=3)
    args = {k: inp[k] for k in ("counts", "lat_cur", "text_ids", "text_mask", "state",
                                "state_valid")}
    noise = inp["actions"]
    prefix = {s: torch.randn_like(v) for s, v in noise.items()}
    cache = m.prefill(**args)
    # static KV: the action slots after the context are overwritten in place at every step
    static = m.prefill(**args, reserve=m.action_tokens(m.cfg.model.horizon))
    for P in (0, 3):
        a = euler_sample(lambda x, sg: m(actions=x, act_sigma=sg, **args)[1], noise, 4,
                         prefix=prefix, prefix_len=P)
        b = euler_sample(lambda x, sg: m.action_step(cache, x, sg), noise, 4, prefix=prefix,
                         prefix_len=P)
        c = euler_sample(lambda x, sg: m.action_step(static, x, sg), noise, 4, prefix=prefix,
                         prefix_len=P)
        for s in a:
            torch.testing.assert_close(b[s], a[s], atol=1e-5, rtol=0)
            torch.testing.assert_close(c[s], b[s], atol=1e-6, rtol=0)


def _nav_episode(poses):
    T = len(poses)
    return {"stream": "nav", "frames": np.zeros((T, 4, 4, 3), np.uint8),
            "base_pose": np.asarray(poses, np.float32), "state": np.zeros((T, 3), np.float32),
            "bbox": np.zeros((T, 4), np.float32), "bbox_valid": np.ones(T, bool),
            "map_uv": np.zeros((T, 2), np.float32), "map_uv_valid": np.ones(T, bool)}


def test_velocity_targets_of_constant_speed_motion_equal_the_speed():
    cfg = apply(get_preset("tiny"), "velocity_actions")
    dt, v, th = 1 / 15, 0.42, 0.7
    k = np.arange(30)
    line = np.stack([1.0 + v * k * dt * math.cos(th), -2.0 + v * k * dt * math.sin(th),
                     np.full(30, th)], 1)
    tgt, val = window_targets(_nav_episode(line), 4, 8, cfg)
    assert tgt.shape == (8, 2 + 6) and val[:, :2].all()
    np.testing.assert_allclose(tgt[:, 0], v, atol=1e-4)  # m/s
    np.testing.assert_allclose(tgt[:, 1], 0.0, atol=1e-4)
    w = 0.9  # on an arc of radius v / w, crossing the +-pi heading wrap: v forward and omega
    ang = 2.8 + w * k * dt
    arc = np.stack([v / w * np.sin(ang), -v / w * np.cos(ang),
                    (ang + np.pi) % (2 * np.pi) - np.pi], 1)
    tgt, val = window_targets(_nav_episode(arc), 3, 8, cfg)
    assert val[:, :2].all()
    np.testing.assert_allclose(tgt[:, 1], w, atol=1e-3)  # rad/s
    np.testing.assert_allclose(tgt[:, 0], v * np.sinc(w * dt / np.pi), atol=1e-4)  # chord
    tgt, val = window_targets(_nav_episode(arc), 24, 8, cfg)
    assert val[:5, :2].all() and not val[5:, :2].any()  # ticks past the episode end are masked
    pose_tgt, _ = window_targets(_nav_episode(line), 4, 8)  # default: pose increments
    np.testing.assert_allclose(pose_tgt[:, 0], v * dt * np.arange(1, 9), atol=1e-4)


def test_aux_ablations_remove_the_dims():
    tiny = get_preset("tiny")
    ep = synthetic_episodes(1, 0, 20, seed=1, hw=(32, 48))[0]
    full, _ = window_targets(ep, 2, 8, tiny)
    for name, cols in (("no_bbox", [7, 8]), ("no_map", [3, 4, 5, 6]), ("no_bbox_no_map", [])):
        cfg = apply(tiny, name)
        tgt, val = window_targets(ep, 2, 8, cfg)
        assert tgt.shape == (8, 3 + len(cols)) == val.shape
        assert action_layout(cfg).dim("nav") == 3 + len(cols)
        np.testing.assert_array_equal(tgt, full[:, [0, 1, 2, *cols]])
    cfg = apply(tiny, "no_bbox_no_map")
    torch.manual_seed(0)
    out = training_losses(UniWAM(cfg), build_tokenizer(cfg.tokenizer), cfg.fake_batch(2, 2), cfg,
                          torch.Generator().manual_seed(0))
    assert out["nav_aux"].item() == 0.0 and out["nav_act"].item() > 0


def test_eef_base_frame_targets_and_policy_conversion(episodes, tokenizer, obs, tmp_path):
    cfg = apply(get_preset("tiny"), "eef_base")
    ep = episodes[2]
    cam, val = window_targets(ep, 3, 8)
    base, _ = window_targets(ep, 3, 8, cfg)
    T = ep["T_base_cam"][4]
    np.testing.assert_allclose(base[:, :20], np.where(val[:, :20], eef_change_frame(
        cam[:, :20], T), 0.0), atol=1e-5)
    back = eef_change_frame(base[:, :20], np.linalg.inv(T))
    np.testing.assert_allclose(back[:, :10], cam[:, :10], atol=1e-5)  # arm 0 (present)
    assert abs(float(base[0, 2] - cam[0, 2])) > 0.05  # a different frame indeed
    with pytest.raises(ValueError, match="T_base_cam"):
        window_targets({k: v for k, v in ep.items() if k != "T_base_cam"}, 3, 8, cfg)
    # policy: base-frame prediction -> camera frame with obs["T_base_cam"]
    src = InMemorySource(episodes)
    stats = compute_norm_stats([src], cfg, max_windows=40)
    torch.manual_seed(0)
    save_checkpoint(str(tmp_path), UniWAM(cfg), tokenizer, cfg, stats, {"step": 0})
    pol = load_policy(str(tmp_path), streams=["manip"])
    with pytest.raises(ValueError, match="T_base_cam"):
        pol.infer({k: v for k, v in obs.items() if k != "T_base_cam"})
    eye = pol.infer({**obs, "T_base_cam": np.eye(4, dtype=np.float32)})["manip"]  # = base frame
    pol.reset()
    out = pol.infer(obs)["manip"]
    np.testing.assert_allclose(out, eef_change_frame(eye, np.linalg.inv(obs["T_base_cam"])),
                               atol=1e-5)


@torch.no_grad()
def test_compiled_static_kv_step_of_separate_experts_equals_eager():
    """What the ``compilefull+cudagraph`` modes run for arch "separate", less the CUDA graph:
    the prefill and the action step each compiled whole by inductor. Its per-stream row slices
    route rows to two action DiTs inside one graph, the one layout the default arch does not
    cover (about 60 s of compilation on a 2-core CPU)."""
    m = _model("b_separate")
    inp = model_inputs(m.cfg, {"manip": 2, "nav": 1}, seed=3)
    args = {k: inp[k] for k in ("counts", "lat_cur", "text_ids", "text_mask", "state",
                                "state_valid")}
    noise = inp["actions"]
    prefix = {s: torch.randn_like(v) for s, v in noise.items()}
    R = m.action_tokens(m.cfg.model.horizon)
    ref_cache = m.prefill(**args, reserve=R)
    cache = torch.compile(m.prefill, dynamic=False)(**args, reserve=R)
    step = torch.compile(m.action_step, dynamic=False)
    a = euler_sample(lambda x, sg: m.action_step(ref_cache, x, sg), noise, 4, prefix=prefix,
                     prefix_len=3)
    b = euler_sample(lambda x, sg: step(cache, x, sg), noise, 4, prefix=prefix, prefix_len=3)
    for s in a:
        torch.testing.assert_close(b[s], a[s], atol=1e-5, rtol=0)


@pytest.mark.parametrize("name", ["a_unified", "c_concat"])
@torch.no_grad()
def test_a_joint_row_without_its_other_stream_keeps_those_dims_on_the_placeholder_path(name, tokenizer):
    """Joint layouts: a row whose other stream is not run (an unpaired row, e.g. ``map-nav``) was
    trained with a zero placeholder there, so the sampler keeps those dims at sigma * eps (0 at the
    end); when both streams run, every row predicts both."""
    from uniwam_policy.inference import ActionSampler

    m = _model(name)
    cfg, lay = m.cfg, m.layout
    g = torch.Generator().manual_seed(5)

    def run(counts):
        B = sum(counts.values())
        frame = torch.rand(B, 3, *cfg.tokenizer.canvas_hw, generator=g) * 2 - 1
        ids, tmask = m.text.tokenize(["go to the table"] * B)
        state, sv = torch.randn(B, cfg.model.state_dim, generator=g), torch.ones(B, dtype=torch.bool)
        noise = {s: torch.randn(n, cfg.model.horizon, lay.row_dim(s), generator=g) for s, n in counts.items() if n}
        return ActionSampler(m, tokenizer, 4)(counts, frame, ids, tmask, state, sv, noise)

    def other(x, row, o):
        return lay.get(row, o, x[row])

    nav_only = run({"manip": 0, "nav": 1})
    assert torch.count_nonzero(other(nav_only, "nav", "manip")) == 0
    assert other(nav_only, "nav", "nav").abs().max() > 1e-3
    both = run({"manip": 1, "nav": 1})
    assert other(both, "nav", "manip").abs().max() > 1e-3 and other(both, "manip", "nav").abs().max() > 1e-3


@pytest.mark.parametrize("name,cross", [("d_mixed_independent", True), ("b_separate", True),
                                        ("d_mixed_independent", False)])
@torch.no_grad()
def test_prefill_with_packed_context_kv_equals_per_layer_projections(name, cross):
    """``prefill(ctx_kv=pack_context_kv())`` computes every layer's cross-attention K/V of the
    context in one GEMM: the cache (self-attention K/V, the action expert's cross K/V) and the
    steps on it are the per-layer prefill's, for the default arch, for two action experts (only
    the video projections packed) and without action cross-attention (video only)."""
    import dataclasses

    m = _model(name)
    if not cross:
        cfg = dataclasses.replace(m.cfg, model=dataclasses.replace(m.cfg.model,
                                                                    action_cross_attn=False))
        torch.manual_seed(0)
        m = UniWAM(cfg).eval()
    per = {"d_mixed_independent": 4 if cross else 2, "b_separate": 2}[name]
    assert len(m.context_kv_linears()) == per * len(m.layers)
    inp = model_inputs(m.cfg, {"manip": 2, "nav": 1}, seed=3)
    args = {k: inp[k] for k in ("counts", "lat_cur", "text_ids", "text_mask", "state",
                                "state_valid")}
    R = m.action_tokens(m.cfg.model.horizon)
    ref = m.prefill(**args, reserve=R)
    packed = m.pack_context_kv()
    got = m.prefill(**args, reserve=R, ctx_kv=packed)
    for a, b in [*zip(ref.k, got.k, strict=True), *zip(ref.v, got.v, strict=True)]:
        torch.testing.assert_close(b, a, atol=1e-6, rtol=0)
    for a, b in [*zip(ref.ck, got.ck, strict=True), *zip(ref.cv, got.cv, strict=True)]:
        assert (a is None) == (not cross) and (b is None) == (a is None)
        if a is not None:
            torch.testing.assert_close(b, a, atol=1e-6, rtol=0)
    noise = inp["actions"]
    a = euler_sample(lambda x, sg: m.action_step(ref, x, sg), noise, 3)
    b = euler_sample(lambda x, sg: m.action_step(got, x, sg), noise, 3)
    for s in a:
        torch.testing.assert_close(b[s], a[s], atol=1e-6, rtol=0)
    # a stale copy gives other keys; refreshing it in place (the sampler's path) mends that
    m.layers[0].video.cv.weight.add_(0.5)  # changes the video stream, so later keys
    stale = m.prefill(**args, reserve=R, ctx_kv=packed)
    fresh = m.prefill(**args, reserve=R)
    assert (stale.k[-1] - fresh.k[-1]).abs().max() > 1e-3
    w_ptr = packed[0].data_ptr()
    assert m.pack_context_kv(out=packed)[0].data_ptr() == w_ptr
    torch.testing.assert_close(m.prefill(**args, reserve=R, ctx_kv=packed).k[-1], fresh.k[-1],
                               atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match=r"packed context K/V weights must be \("):
        m.prefill(**args, ctx_kv=(packed[0][:-1], packed[1][:-1]))
