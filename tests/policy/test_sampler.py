"""Independent stream sampling q(d, i): stream/idle proportions, separation, joint mode."""

import numpy as np
import pytest
from uniwam_policy.config import get_preset
from uniwam_policy.data import InMemorySource, synthetic_episodes
from uniwam_policy.sampler import StreamSampler


@pytest.fixture(scope="module")
def sources():
    eps = synthetic_episodes(12, 12, 60, seed=0, hw=(32, 48))
    nav_only = InMemorySource(eps[:6], name="nav_only", weight=1.0)
    mixed = InMemorySource(eps[6:], name="mixed", weight=3.0)  # 6 nav + 12 manip episodes
    return [nav_only, mixed]


def _stats(sampler, n_batches=300, B=8, seed=0):
    # (rejection of delta-close windows biases the draws slightly away from q(d, i))
    rng = np.random.default_rng(seed)
    src, stream, active = [], [], []
    for _ in range(n_batches):
        picks = sampler.draw(rng, B)
        keys = [(d, e) for d, e, _ in picks]
        for (d, e, t) in picks:  # no duplicate / delta-close windows within the batch
            close = [t2 for (d2, e2, t2) in picks if (d2, e2) == (d, e) and t2 != t]
            assert all(abs(t - t2) >= sampler.cfg.train.min_start_sep for t2 in close)
        assert len(set(picks)) == len(picks) and len(keys) == B
        for d, e, t in picks:
            ix = sampler.index[d]
            j = np.flatnonzero((ix.ep == e) & (ix.start == t))[0]
            src.append(d)
            stream.append(int(ix.stream[j]))
            active.append(bool(ix.active[j]))
    return np.array(src), np.array(stream), np.array(active)


def test_independent_sampling_proportions(sources):
    cfg = get_preset("tiny").replace(train={"nav_fraction": 0.5})
    assert (cfg.train.nav_idle_fraction, cfg.train.idle_fraction) == (0.15, 0.2)  # the report's
    s = StreamSampler(sources, cfg)
    src, stream, active = _stats(s)
    assert abs((src == 1).mean() - 0.75) < 0.04  # alpha = 1 : 3
    assert abs((stream[src == 1] == 0).mean() - 0.5) < 0.05  # nav share inside the mixed source
    for st, idle in ((0, 0.15), (1, 0.2)):  # idle windows keep their set proportion in each stream
        m = stream == st
        assert abs((~active[m]).mean() - idle) < 0.05
    s = StreamSampler(sources, cfg.replace(train={"nav_idle_fraction": 0.4}))
    src, stream, active = _stats(s)
    assert abs((~active[stream == 0]).mean() - 0.4) < 0.05 and abs((~active[stream == 1]).mean() - 0.2) < 0.05


def test_a_config_saved_before_the_nav_idle_share_keeps_one_share():
    from uniwam_policy.config import UniWAMConfig

    d = get_preset("tiny").to_dict()
    del d["train"]["nav_idle_fraction"]
    d["train"]["idle_fraction"] = 0.3
    assert UniWAMConfig.from_dict(d).train.nav_idle_fraction == 0.3


def test_joint_sampling_is_uniform_over_windows(sources):
    cfg = get_preset("tiny").replace(train={"joint_sampling": True})
    s = StreamSampler(sources, cfg)
    src, stream, active = _stats(s)
    n0, n1 = (len(ix.ep) for ix in s.index)
    assert abs((src == 1).mean() - n1 / (n0 + n1)) < 0.04
    idle_all = np.mean(np.concatenate([~ix.active for ix in s.index]))
    assert abs((~active).mean() - idle_all) < 0.05


def test_too_small_dataset_raises(sources):
    cfg = get_preset("tiny").replace(train={"min_start_sep": 200})
    s = StreamSampler(sources[:1], cfg)
    with pytest.raises(ValueError, match="min_start_sep"):
        s.draw(np.random.default_rng(0), 8)


@pytest.fixture(scope="module")
def paired():
    """8 trajectories, each a frame-aligned nav and manip episode sharing an episode_id."""
    return synthetic_episodes(8, 8, 40, seed=3, hw=(32, 48), paired=True)


def test_joint_sampling_draws_both_streams_of_a_trajectory_at_one_frame(paired):
    cfg = get_preset("tiny").replace(train={"joint_sampling": True})
    s = StreamSampler([InMemorySource(paired)], cfg)
    assert s.n_unpaired == 0 and len(s.index[0].ep) == 8 * 39  # one sample per (trajectory, t)
    rng = np.random.default_rng(0)
    for B in (8, 7):
        picks = s.draw(rng, B)
        assert len(picks) == B
        pairs = [picks[i: i + 2] for i in range(0, B - 1, 2)]
        for (_, e, t), (_, e2, t2) in pairs:  # the nav row and the manip row of one sample
            assert t == t2 and paired[e]["episode_id"] == paired[e2]["episode_id"]
            assert {paired[e]["stream"], paired[e2]["stream"]} == {"nav", "manip"}
    # under a joint-vector layout every row of a pair is supervised on both streams
    import torch
    from uniwam_policy.data import collate, compute_norm_stats
    from uniwam_policy.model import action_layout
    from uniwam_policy.objective import noised_inputs

    for arch, joint in (("unified", True), ("concat", True), ("mixed", False)):
        c = cfg.replace(model={"arch": arch})
        src = InMemorySource(paired)
        sam = StreamSampler([src], c)
        batch = collate(sam.sample(np.random.default_rng(1), 8), c, compute_norm_stats([src], c, max_windows=40))
        assert batch["counts"] == {"manip": 4, "nav": 4}
        assert ("partner_target_nav" in batch) == joint
        if not joint:
            continue
        lay = action_layout(c)
        noise = {"sig_v": torch.zeros(8), "eps_v": torch.zeros(8, 1, 1, 1, 1), "sig_a": torch.full((8,), 0.5),
                 "P": torch.zeros(8, dtype=torch.long),
                 "eps_manip": torch.zeros(4, c.model.horizon, lay.row_dim("manip")),
                 "eps_nav": torch.zeros(4, c.model.horizon, lay.row_dim("nav"))}
        _, _, _, _, _, valid = noised_inputs(lay, batch, torch.zeros(8, 1, 1, 1, 1), noise, "cpu")
        o = lay.offset("nav", "manip")
        assert valid["nav"][..., o: o + lay.act["manip"]].any()  # nav rows supervise the arm dims
        assert valid["manip"][..., : lay.act["nav"]].any()  # manip rows the base dims


def test_joint_sampling_keeps_unpaired_episodes_as_one_stream_samples(paired, sources):
    cfg = get_preset("tiny").replace(train={"joint_sampling": True})
    s = StreamSampler([InMemorySource(paired), sources[0]], cfg)
    assert s.n_unpaired == len(sources[0])
    assert not s.partner[1] and len(s.partner[0]) == 16
    # the independent sampler ignores the pairing
    assert not any(StreamSampler([InMemorySource(paired)], get_preset("tiny")).partner)


def test_pairs_must_be_frame_aligned_and_unique(paired):
    cfg = get_preset("tiny").replace(train={"joint_sampling": True})
    short = {**paired[8], "frames": paired[8]["frames"][:30]}
    for k in ("eef", "tracks", "track_vis", "state", "active", "T_base_cam"):
        if k in short:
            short[k] = short[k][:30]
    with pytest.raises(ValueError, match="frame-aligned"):
        StreamSampler([InMemorySource([paired[0], short])], cfg)
    with pytest.raises(ValueError, match="share episode_id"):
        StreamSampler([InMemorySource([paired[0], {**paired[1], "episode_id": "syn0"}])], cfg)


def test_exported_file_names_pair_the_two_streams(paired, tmp_path):
    from uniwam_policy.data import from_directory, save_episode

    (tmp_path / "task").mkdir()
    for e in paired[:2] + paired[8:10]:
        ep = {k: v for k, v in e.items() if k != "episode_id"}
        save_episode(str(tmp_path / "task" / f"{e['episode_id']}.{e['stream']}.npz"), ep)
    src = from_directory(str(tmp_path))
    assert sorted({src[i]["episode_id"] for i in range(len(src))}) == ["task/syn0", "task/syn1"]
    s = StreamSampler([src], get_preset("tiny").replace(train={"joint_sampling": True}))
    assert len(s.partner[0]) == 4 and s.n_unpaired == 0
