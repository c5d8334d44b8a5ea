"""Data contract: npz round trip without pickle, SE(2) nav targets, manip masks."""

import os

import numpy as np
import pytest
from uniwam_policy.data import (
    from_directory,
    save_episode,
    se2_relative,
    synthetic_episodes,
    window_targets,
)


def test_npz_round_trip(tmp_path):
    eps = synthetic_episodes(1, 1, 12, seed=0, hw=(32, 48))
    for i, ep in enumerate(eps):
        save_episode(str(tmp_path / f"ep{i}.npz"), ep)
    src = from_directory(str(tmp_path))
    assert len(src) == 2
    for a, b in zip(eps, [src[0], src[1]], strict=True):
        assert a["stream"] == b["stream"] and a["instruction"] == b["instruction"]
        for k, v in a.items():
            if isinstance(v, np.ndarray):
                np.testing.assert_array_equal(v, b[k])
    with pytest.raises(ValueError, match="stream"):
        save_episode(str(tmp_path / "bad.npz"), {**eps[0], "stream": "arm"})


def test_nav_targets_are_se2_relative():
    ep = synthetic_episodes(1, 0, 20, seed=1, hw=(32, 48))[0]
    t, H = 3, 5
    tgt, val = window_targets(ep, t, H)
    p0, p = ep["base_pose"][t], ep["base_pose"][t + 1: t + 1 + H]
    c, s = np.cos(p0[2]), np.sin(p0[2])
    R = np.array([[c, -s], [s, c]])
    np.testing.assert_allclose(tgt[:, :2], (p[:, :2] - p0[:2]) @ R, atol=1e-5)
    np.testing.assert_allclose(tgt[:, 2], p[:, 2] - p0[2], atol=1e-5)
    # a pure forward step in the base frame is +x
    d = se2_relative(np.array([1.0, 2.0, np.pi / 2]), np.array([1.0, 2.5, np.pi / 2]))
    np.testing.assert_allclose(d, [0.5, 0.0, 0.0], atol=1e-6)
    # padding past the episode end is masked
    tgt, val = window_targets(ep, 17, H)
    assert val[:2].all() and not val[2:].any()


def test_manip_absent_arm_and_invisible_tracks_are_masked():
    eps = synthetic_episodes(0, 6, 16, seed=2, hw=(32, 48))
    one = next(e for e in eps if not e["arm_mask"][1])
    tgt, val = window_targets(one, 0, 4)
    assert val[:, :10].all() and not val[:, 10:20].any()
    assert not val[:, [22, 23, 25]].any()  # right-arm track u, v and visibility
    assert (tgt[:, 10:20] == 0).all()


def _saved(tmp_path, n=3):
    eps = synthetic_episodes(n, 0, 12, seed=3, hw=(32, 48))
    for i, ep in enumerate(eps):
        save_episode(str(tmp_path / f"ep{i}.npz"), ep)
    return eps


def test_frame_cache_is_a_bounded_lru(tmp_path):
    from uniwam_policy.data import _episode_nbytes

    eps = _saved(tmp_path)
    size = _episode_nbytes(from_directory(str(tmp_path), cache_bytes=0)[0])
    assert size == sum(v.nbytes for v in eps[0].values() if isinstance(v, np.ndarray)) > 0
    src = from_directory(str(tmp_path), cache_bytes=2 * size + size // 2)  # room for two episodes
    first = src[0]
    assert src[0] is first  # a hit is the kept dict
    src[1], src[2]  # noqa: B018 - loading 2 evicts 0, the least recently used
    assert list(src._cache) == [1, 2] and src._cached_bytes == 2 * size <= src.cache_bytes
    again = src[0]  # read from disk again, as a new dict with equal arrays; 1 is evicted now
    assert again is not first and list(src._cache) == [2, 0]
    for k, v in first.items():
        if isinstance(v, np.ndarray):
            np.testing.assert_array_equal(v, again[k])
        else:
            assert v == again[k]
    src[2]  # noqa: B018 - a hit moves 2 to the back: 0 goes next
    src[1]  # noqa: B018
    assert list(src._cache) == [2, 1] and src._cached_bytes <= src.cache_bytes


def test_an_episode_over_the_budget_is_returned_but_not_kept(tmp_path):
    eps = _saved(tmp_path, 1)
    src = from_directory(str(tmp_path), cache_bytes=1000)  # an episode is ~55 kB of frames
    ep = src[0]
    np.testing.assert_array_equal(ep["frames"], eps[0]["frames"])
    assert not src._cache and src._cached_bytes == 0 and src[0] is not ep


def test_cache_budget_from_the_environment(tmp_path, monkeypatch):
    _saved(tmp_path, 1)
    monkeypatch.delenv("UNIWAM_DATA_CACHE_GB", raising=False)
    assert from_directory(str(tmp_path)).cache_bytes == 8 * 2**30
    monkeypatch.setenv("UNIWAM_DATA_CACHE_GB", "0.5")
    assert from_directory(str(tmp_path)).cache_bytes == 2**29
    assert from_directory(str(tmp_path), cache_bytes=123).cache_bytes == 123  # the argument wins
    for bad in ("lots", "-1", "nan", "inf"):
        monkeypatch.setenv("UNIWAM_DATA_CACHE_GB", bad)
        with pytest.raises(ValueError, match=f"UNIWAM_DATA_CACHE_GB must be a number of GiB >= 0.*got '{bad}'"):
            from_directory(str(tmp_path))
    with pytest.raises(ValueError, match="cache_bytes"):
        from_directory(str(tmp_path), cache_bytes=-1)


def test_sampling_through_an_evicting_cache_gives_the_same_windows(tmp_path):
    from uniwam_policy.config import get_preset
    from uniwam_policy.sampler import StreamSampler

    eps = synthetic_episodes(2, 2, 40, seed=4, hw=(32, 48))
    for i, ep in enumerate(eps):
        save_episode(str(tmp_path / f"ep{i}.npz"), ep)
    cfg = get_preset("tiny")
    kept, none = (StreamSampler([from_directory(str(tmp_path), cache_bytes=c)], cfg) for c in (None, 0))
    a, b = kept.sample(np.random.default_rng(0), 6), none.sample(np.random.default_rng(0), 6)
    for wa, wb in zip(a, b, strict=True):
        np.testing.assert_array_equal(wa.frames, wb.frames)
        np.testing.assert_array_equal(wa.target, wb.target)
        np.testing.assert_array_equal(wa.state, wb.state)
    assert not none.sources[0]._cache and len(kept.sources[0]._cache) == 4


def test_a_window_refuses_nav_frames_of_the_other_wrist_layout():
    from uniwam_policy.config import get_preset
    from uniwam_policy.data import make_window

    cfg = get_preset("tiny")  # nav_wrists=True
    ep = synthetic_episodes(1, 0, 40, seed=0, hw=cfg.tokenizer.canvas_hw)[0]
    make_window(ep, 0, cfg)  # MAP-style nav data carries no flag: accepted under either layout
    make_window({**ep, "nav_wrists": np.array(True)}, 0, cfg)
    with pytest.raises(ValueError, match="without wrist panels.*nav_wrists=True"):
        make_window({**ep, "nav_wrists": np.array(False), "episode_id": "demo/7"}, 0, cfg)
    old = cfg.replace(model={"nav_wrists": False})
    make_window({**ep, "nav_wrists": np.array(False)}, 0, old)
    with pytest.raises(ValueError, match="with wrist panels"):
        make_window({**ep, "nav_wrists": np.array(True)}, 0, old)


def test_a_demo_nav_export_from_before_the_wrist_panels_is_refused_by_name(tmp_path):
    from uniwam_policy.config import get_preset
    from uniwam_policy.data import make_window

    cfg = get_preset("tiny")
    ep = synthetic_episodes(1, 0, 40, seed=0, hw=cfg.tokenizer.canvas_hw)[0]
    save_episode(str(tmp_path / "t_000001.nav.npz"), ep)  # a demo export's name, no nav_wrists key
    save_episode(str(tmp_path / "map_000002.npz"), ep)  # a MAP-Data export's name
    src = from_directory(str(tmp_path))
    by_name = {os.path.basename(f): src[i] for i, f in enumerate(src.files)}
    with pytest.raises(ValueError, match="t_000001.*without wrist panels"):
        make_window(by_name["t_000001.nav.npz"], 0, cfg)
    make_window(by_name["map_000002.npz"], 0, cfg)
