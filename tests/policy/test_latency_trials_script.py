"""scripts/latency_trials.sh (its trials need a GPU): names are checked before any trial runs,
and the summary ratios each result to the baseline of its own preset."""

import json
import subprocess
import sys

from _scripts import REPO


def _run(tmp_path, trials):
    env = {"PATH": "/usr/bin:/bin", "OUT": str(tmp_path), "TRIALS": trials, "PY": sys.executable}
    return subprocess.run(["bash", str(REPO / "scripts/latency_trials.sh")], env=env, cwd=REPO,
                          capture_output=True, text=True, timeout=60)


def _result(path, preset, median_ms):
    path.write_text(json.dumps({"device": "test card", "latency": [
        {"preset": preset, "modes": {"compilefull+cudagraph": {"median_ms": median_ms}}}]}))


def test_unknown_trial_is_refused_before_anything_runs(tmp_path):
    r = _run(tmp_path, "base nosuch@paper-noax")
    assert r.returncode == 2
    assert "unknown trial nosuch in nosuch@paper-noax" in r.stderr and "combo" in r.stderr
    assert not list(tmp_path.glob("lat_*"))


def test_summary_compares_each_trial_with_its_presets_baseline(tmp_path):
    _result(tmp_path / "lat_base.json", "paper", 40.0)
    _result(tmp_path / "lat_pdl.json", "paper", 38.0)
    _result(tmp_path / "lat_base_paper-noax.json", "paper-noax", 30.0)
    _result(tmp_path / "lat_pdl_paper-noax.json", "paper-noax", 27.0)
    _result(tmp_path / "lat_flex_medium.json", "medium", 9.0)  # no baseline of its preset
    r = _run(tmp_path, "")  # no trials: the summary of what OUT holds
    assert r.returncode == 0, r.stderr
    rows = json.loads((tmp_path / "lat_summary.json").read_text())
    assert rows["pdl"]["vs_base"] == 38.0 / 40.0
    assert rows["pdl_paper-noax"]["vs_base"] == 27.0 / 30.0
    assert rows["flex_medium"]["vs_base"] is None and rows["flex_medium"]["best_median_ms"] == 9.0
    assert "0.950 x base" in r.stdout
