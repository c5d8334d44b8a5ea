"""Render-quality presets on a real scene: draft drops anti-aliasing only, ids stay exact."""

import numpy as np
import pytest

import uniwam_sim
from uniwam_sim.datagen.demos import DemoConfig, _same_settings
from uniwam_sim.errors import UnknownNameError
from uniwam_sim.render import RENDER_QUALITY, Renderer


@pytest.fixture(scope="module")
def env():
    e = uniwam_sim.make("map-nav", embodiment="cobot_magic", seed=0, cameras=())
    e.reset(seed=3, options={"range": "short"})
    yield e
    e.close()


def test_draft_differs_from_fast_only_at_edges_and_restores_the_model(env):
    m, d = env.model, env.data
    samples = m.vis.quality.offsamples
    assert samples > 0  # the model multisamples; draft must not change that for others
    fast, draft = Renderer(m, 192, 160, "fast"), Renderer(m, 192, 160, "draft")
    try:
        assert m.vis.quality.offsamples == samples
        cams = [m.camera(i).name for i in range(m.ncam)]
        for cam in cams:
            a = fast.render(d, cam).astype(int)
            b = draft.render(d, cam).astype(int)
            assert b.std() > 5  # a real scene
            changed = np.abs(a - b).max(-1) > 8
            # aliasing moves edge pixels only: some, but few
            assert 0 < changed.mean() < 0.15, (cam, changed.mean())
            # segmentation has no blending, so multisampling changes no id
            np.testing.assert_array_equal(fast.segmentation(d, cam), draft.segmentation(d, cam))
    finally:
        fast.close()
        draft.close()


def test_unknown_quality_names_the_valid_ones(env):
    with pytest.raises(UnknownNameError, match="draft"):
        Renderer(env.model, 64, 64, "drfat")
    with pytest.raises(UnknownNameError, match="render quality"):
        DemoConfig(task="mm-storage-box", episodes=1, render_quality="best")
    assert set(RENDER_QUALITY) == {"fast", "quality", "draft"}


def test_demo_rows_from_before_the_setting_count_as_fast():
    # a manifest row written before render_quality was recorded is reused by a fast rerun only
    fast = DemoConfig(task="mm-storage-box", episodes=1)
    draft = DemoConfig(task="mm-storage-box", episodes=1, render_quality="draft")
    old_row = {k: v for k, v in fast.settings().items() if k != "render_quality"}
    assert _same_settings(old_row, fast)
    assert not _same_settings(old_row, draft)
    assert _same_settings(draft.settings(), draft) and not _same_settings(draft.settings(), fast)
