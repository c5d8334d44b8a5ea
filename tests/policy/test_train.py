"""2-step train then resume; checkpoints load without pickle."""

import json
import os
import pickle

import pytest
import torch
from safetensors.torch import load_file
from uniwam_policy.checkpoint import load_checkpoint
from uniwam_policy.train import main

ARGS = ["--preset", "tiny", "--data", "synthetic:2:2:40", "--seed", "0", "--tokenizer-steps",
        "3", "--log-every", "1", "--batch-size", "4", "--no-progress"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    a = str(tmp_path_factory.mktemp("resumed"))
    b = str(tmp_path_factory.mktemp("straight"))
    assert main(ARGS + ["--steps", "2", "--out", a]) == 0
    w2 = load_file(os.path.join(a, "model.safetensors"))
    assert main(ARGS + ["--steps", "4", "--out", a]) == 0
    assert main(ARGS + ["--steps", "4", "--out", b]) == 0
    return a, b, w2


def test_train_two_steps_then_resume(runs):
    a, b, w2 = runs
    rows = [json.loads(x) for x in open(os.path.join(a, "train_log.jsonl"))]
    assert [r["step"] for r in rows] == [1, 2, 3, 4]
    for r in rows:
        for k in ("loss", "video", "nav_act", "nav_aux", "manip_act", "manip_aux"):
            assert k in r and r[k] == r[k]  # present, not NaN
    assert json.load(open(os.path.join(a, "train_state.json")))["step"] == 4
    assert os.path.isfile(os.path.join(a, "loss_curve.png"))
    w4 = load_file(os.path.join(a, "model.safetensors"))
    wb = load_file(os.path.join(b, "model.safetensors"))
    # weights continued from step 2 (changed), and 2 + 2 steps == 4 straight steps
    assert any(not torch.equal(w2[k], w4[k]) for k in w4 if k.startswith("model."))
    for k in w4:
        if k.startswith("tokenizer."):
            assert torch.equal(w2[k], w4[k]), k  # tokenizer frozen after its phase
        torch.testing.assert_close(w4[k], wb[k], atol=1e-5, rtol=1e-4)
    ra = [json.loads(x) for x in open(os.path.join(b, "train_log.jsonl"))]
    assert abs(ra[-1]["loss"] - rows[-1]["loss"]) < 1e-4


def test_rerunning_a_finished_run_leaves_its_files_untouched(runs):
    a = runs[0]
    before = {f: os.stat(os.path.join(a, f)).st_mtime_ns for f in os.listdir(a)}
    assert main(ARGS + ["--steps", "4", "--out", a]) == 0  # already at step 4
    assert main(ARGS + ["--steps", "3", "--out", a]) == 0  # fewer steps than done
    assert {f: os.stat(os.path.join(a, f)).st_mtime_ns for f in os.listdir(a)} == before


def test_checkpoint_loads_without_pickle(runs, monkeypatch):
    a = runs[0]
    files = sorted(os.listdir(a))
    assert not [f for f in files if f.endswith((".pt", ".pth", ".pkl", ".bin", ".ckpt"))], files

    def boom(*args, **kw):
        raise AssertionError("pickle used while loading a checkpoint")

    monkeypatch.setattr(torch, "load", boom)
    monkeypatch.setattr(pickle, "load", boom)
    monkeypatch.setattr(pickle, "loads", boom)
    monkeypatch.setattr(pickle, "Unpickler", boom)
    model, tok, cfg, stats, state = load_checkpoint(a)
    assert state["step"] == 4 and cfg.name == "tiny"
    assert set(stats.q01) == {"nav", "manip", "state"}


def test_data_weight_spec(tmp_path):
    from uniwam_policy.train import _split_weight

    (tmp_path / "odd:name").mkdir()
    assert _split_weight(str(tmp_path / "d")) == (str(tmp_path / "d"), 1.0)
    assert _split_weight(str(tmp_path / "d") + ":0.7") == (str(tmp_path / "d"), 0.7)
    assert _split_weight(str(tmp_path / "odd:name")) == (str(tmp_path / "odd:name"), 1.0)
    with pytest.raises(ValueError, match="weight"):
        _split_weight(str(tmp_path / "d") + ":-1")


def test_max_minutes_stops_early_with_a_checkpoint(tmp_path):
    out = str(tmp_path / "budget")
    # a budget of ~0 s: the first step passes it, is logged and checkpointed, then training stops
    assert main(ARGS + ["--steps", "50", "--out", out, "--max-minutes", "1e-6"]) == 0
    state = json.load(open(os.path.join(out, "train_state.json")))
    assert state["step"] == 1
    rows = [json.loads(x) for x in open(os.path.join(out, "train_log.jsonl"))]
    assert rows[-1]["step"] == 1
    with pytest.raises(ValueError, match="max-minutes"):
        main(ARGS + ["--steps", "2", "--out", out, "--max-minutes", "0"])


def test_export_checkpoint_bf16_loads_close_to_fp32(runs, tmp_path):
    from uniwam_policy.checkpoint import export_checkpoint

    a = runs[0]
    info = export_checkpoint(a, str(tmp_path / "ship"))
    fp32 = os.path.getsize(os.path.join(a, "model.safetensors"))
    assert info["bytes"] < 0.6 * fp32  # bf16 halves the floating weights
    assert not os.path.exists(tmp_path / "ship" / "optimizer.safetensors")
    m32, *_ = load_checkpoint(a)
    m16, _, _, _, state = load_checkpoint(str(tmp_path / "ship"))
    assert state["exported_dtype"] == "bfloat16"
    for (k, p), q in zip(m32.state_dict().items(), m16.state_dict().values(), strict=True):
        assert q.dtype == p.dtype, k  # cast back to the model's dtype on load
        torch.testing.assert_close(q, p, atol=2e-2, rtol=1e-2)
    with pytest.raises(ValueError, match="differ"):
        export_checkpoint(a, a)


def test_tokenizer_from_shares_the_frozen_tokenizer(runs, tmp_path):
    a = runs[0]
    out = str(tmp_path / "shared_tok")
    # a different variant and seed, same tokenizer config: no tokenizer phase, its weights reused
    assert main(ARGS + ["--steps", "1", "--out", out, "--seed", "3", "--tokenizer-from", a,
                        "--variant", "no_causal_mask"]) == 0
    assert not os.path.exists(os.path.join(out, "tokenizer_log.jsonl"))
    wa, wo = load_file(os.path.join(a, "model.safetensors")), load_file(
        os.path.join(out, "model.safetensors"))
    tok_keys = [k for k in wa if k.startswith("tokenizer.")]
    assert tok_keys and all(torch.equal(wa[k], wo[k]) for k in tok_keys)
    state = json.load(open(os.path.join(out, "train_state.json")))
    assert state["tokenizer_from"] == os.path.abspath(a) and state["step"] == 1
    with pytest.raises(ValueError, match="tokenizer in"):  # another canvas: refused by name
        main(["--preset", "small", "--data", "synthetic:1:1:40", "--steps", "1", "--no-progress",
              "--out", str(tmp_path / "bad"), "--tokenizer-from", a])


def test_latent_stats_fit_on_data_with_fewer_than_16_separated_windows(tmp_path, capsys):
    # 2 episodes of 12 frames: 22 windows, but few that are min_start_sep=8 apart; the latent
    # statistics used to ask for 16 of them and fail with "lower the batch size"
    out = str(tmp_path / "small")
    assert main(["--preset", "tiny", "--data", "synthetic:1:1:12", "--steps", "1", "--no-progress",
                 "--batch-size", "1", "--tokenizer-steps", "1", "--out", out]) == 0
    assert "latent statistics from" in capsys.readouterr().err
    _, tok, *_ = load_checkpoint(out)
    assert torch.isfinite(tok.lat_mean).all() and (tok.lat_std > 0).all()


def test_resume_drops_log_rows_past_the_checkpoint(tmp_path):
    """A process killed between checkpoints has logged steps it will train again on resume:
    the resumed log holds each step once, and time_s counts on from the kept rows."""
    out = str(tmp_path / "killed")
    assert main(ARGS + ["--steps", "2", "--out", out]) == 0
    log = os.path.join(out, "train_log.jsonl")
    kept = [json.loads(x) for x in open(log)]
    with open(log, "a") as f:  # what the killed process wrote after its step-2 checkpoint
        f.write(json.dumps(kept[-1] | {"step": 3, "loss": 99.0, "time_s": 1e6}) + "\n")
        f.write('{"step": 4, "lo')  # and a row cut off mid-write
    assert main(ARGS + ["--steps", "4", "--out", out]) == 0
    rows = [json.loads(x) for x in open(log)]
    assert [r["step"] for r in rows] == [1, 2, 3, 4]
    assert rows[:2] == kept and rows[2]["loss"] != 99.0
    times = [r["time_s"] for r in rows]
    assert times == sorted(times) and times[2] < 1e6
