"""benchmarks/inference.py's --inductor KEY=VALUE and list parsing (the run itself needs a GPU)."""

import pytest
from _scripts import load_repo_script
from torch._inductor import config as inductor_config


@pytest.fixture
def bench():
    return load_repo_script("benchmarks/inference.py")


def test_inductor_entries_are_set_and_recorded(bench):
    before = (inductor_config.triton.enable_pdl, inductor_config.coordinate_descent_tuning)
    try:
        got = bench.set_inductor_config(["triton.enable_pdl=True", "coordinate_descent_tuning=1"])
        assert got == {"triton.enable_pdl": True, "coordinate_descent_tuning": 1}
        assert inductor_config.triton.enable_pdl is True
        assert inductor_config.coordinate_descent_tuning == 1
    finally:
        inductor_config.triton.enable_pdl, inductor_config.coordinate_descent_tuning = before


@pytest.mark.parametrize("item, msg", [("triton.no_such_knob=1", "no such entry"),
                                       ("enable_pdl", "KEY=VALUE"), ("=1", "KEY=VALUE")])
def test_bad_inductor_entries_name_the_problem(bench, item, msg):
    with pytest.raises(ValueError, match=msg):
        bench.set_inductor_config([item])


def test_results_go_to_a_card_named_file_written_whole(bench, tmp_path, monkeypatch):
    import json
    import os

    path = bench.card_path(None, "fused_step", "NVIDIA H100 80GB HBM3")
    assert path.endswith(os.path.join("benchmarks", "results",
                                      "fused_step_NVIDIA_H100_80GB_HBM3.json"))
    assert bench.card_path("x/y.json", "fused_step", "any") == "x/y.json"
    out = tmp_path / "r" / "res.json"
    bench.write_json(str(out), {"a": 1})
    bench.write_json(str(out), {"a": 2})
    assert json.loads(out.read_text()) == {"a": 2} and os.listdir(out.parent) == ["res.json"]

    def broken(obj, f, **kw):  # a run killed mid-write
        f.write("{")
        raise KeyboardInterrupt

    monkeypatch.setattr(bench.json, "dump", broken)
    with pytest.raises(KeyboardInterrupt):
        bench.write_json(str(out), {"a": 3})
    assert json.loads(out.read_text()) == {"a": 2}  # the previous results stay whole


def test_lists_keep_a_tile_spec_whole(bench):
    assert bench.split_list("fused+cudagraph[bn=64,atomic=1],compilefull+cudagraph") == [
        "fused+cudagraph[bn=64,atomic=1]", "compilefull+cudagraph"]
    assert bench.split_list("paper:fused+cudagraph[bn=64,atomic=1]/eager,small") == [
        "paper:fused+cudagraph[bn=64,atomic=1]/eager", "small"]
    assert bench.split_list("eager") == ["eager"]


def test_mode_options_pick_tiles_and_the_two_stream_prefill(bench):
    """``[streams=1]`` selects the two-stream prefill in any compiled static-KV mode, and
    ``[overlap=1]`` the overlapped first step; the other bracket items are the
    fused step's tiles, refused where the fused step is not run."""
    import torch
    from uniwam_policy.config import get_preset
    from uniwam_policy.model import UniWAM
    from uniwam_policy.prefill import TwoStreamPrefill
    from uniwam_policy.tokenizer import build_tokenizer

    cfg = get_preset("tiny")
    torch.manual_seed(0)
    model, tok = UniWAM(cfg).eval(), build_tokenizer(cfg.tokenizer).eval()
    smp = bench._sampler(model, tok, 2, "compilefull[streams=1]", None)
    assert isinstance(smp._prefill, TwoStreamPrefill) and smp.mode == "compilefull"
    # on CPU the default is off: no second stream to overlap with
    assert not isinstance(bench._sampler(model, tok, 2, "compilefull", None)._prefill,
                          TwoStreamPrefill)
    assert not bench._sampler(model, tok, 2, "compilefull[streams=0]", None).prefill_streams
    with pytest.raises(ValueError, match="fused_blocks is for mode 'fused\\+cudagraph'"):
        bench._sampler(model, tok, 2, "compilefull[streams=1,bn=64]", None)
    with pytest.raises(ValueError, match="prefill_streams=True .*not 'eager'"):
        bench._sampler(model, tok, 2, "eager[streams=1]", None)
    # [overlap=1]: the first Euler step beside the prefill (the fused mode's; refused here)
    with pytest.raises(ValueError, match="overlap_first_step=True needs mode 'fused"):
        bench._sampler(model, tok, 2, "compilefull[streams=1,overlap=1]", None)
    assert not bench._sampler(model, tok, 2, "compilefull[overlap=0]", None).overlap_first_step
