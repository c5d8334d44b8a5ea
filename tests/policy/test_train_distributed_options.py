"""``train --distributed`` honours --max-minutes and --tokenizer-from as a 1-process run does,
and refuses to resume with another --seed."""

import json
import os

import pytest
import torch
from _torchrun import ARGS, torchrun, train_log
from safetensors.torch import load_file
from uniwam_policy.train import main


def test_distributed_max_minutes_and_tokenizer_from_match_one_process(tmp_path):
    src, single, ddp = (str(tmp_path / n) for n in ("src", "single", "ddp"))
    assert main(ARGS + ["--steps", "1", "--out", src]) == 0
    # a budget of ~0 s: both stop after step 1 of 50 with a checkpoint, tokenizer taken from src
    extra = ["--tokenizer-from", src, "--max-minutes", "1e-6"]
    assert main(ARGS + ["--steps", "50", "--out", single, *extra]) == 0
    torchrun(ddp, 50, "--strategy", "ddp", *extra)
    wsrc, wr, wd = (load_file(os.path.join(p, "model.safetensors")) for p in (src, single, ddp))
    for p in (single, ddp):
        state = json.load(open(os.path.join(p, "train_state.json")))
        assert state["step"] == 1 and state["tokenizer_from"] == os.path.abspath(src)
        assert not os.path.exists(os.path.join(p, "tokenizer_log.jsonl"))
        assert [r["step"] for r in train_log(p)] == [1]
    for k in wr:
        if k.startswith("tokenizer."):
            assert torch.equal(wd[k], wsrc[k]), k
        torch.testing.assert_close(wd[k], wr[k], atol=1e-5, rtol=1e-4)
    with pytest.raises(AssertionError, match="--seed 0, not --seed 1"):
        torchrun(ddp, 50, "--strategy", "ddp", "--seed", "1")
    assert json.load(open(os.path.join(ddp, "train_state.json")))["step"] == 1
