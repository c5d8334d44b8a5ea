"""npz export integrity: files of episodes gone from the manifest are removed (and nothing else),
and each exported episode says whether its demo succeeded."""

import json
import logging

import numpy as np
import pytest

from uniwam_sim.cli import main


def test_export_npz_removes_stale_episodes_and_flags_success(tmp_path, caplog):
    pytest.importorskip("torch")
    from uniwam_policy.data import from_directory

    from uniwam_sim.datagen.export import ExportError, export_npz

    d, out = tmp_path / "demos", tmp_path / "npz"
    assert main(["demos", "--task", "single-tray", "--episodes", "2", "--seed", "3", "--out", str(d), "--width", "64",
                 "--height", "48", "--max-ticks", "40", "--quiet"]) == 0
    assert main(["label-eef", "--data", str(d), "--quiet"]) == 0
    mf = d / "manifest.jsonl"
    rows = [json.loads(x) for x in mf.read_text().splitlines()]
    keep, gone = rows[0]["id"], rows[1]["id"]
    # 40 ticks are too few to succeed; mark one row a success to tell the flags apart
    rows[0]["success"], rows[1]["success"] = False, True  # a failed demo stays unless --success-only
    mf.write_text("".join(json.dumps(r) + "\n" for r in rows))
    export_npz(d, out)
    assert sorted(p.name for p in out.iterdir()) == sorted(f"{i}{s}" for i in (keep, gone)
                                                           for s in (".manip.npz", ".windows.json"))
    with np.load(out / f"{keep}.manip.npz", allow_pickle=False) as z:
        assert z["success"].shape == () and z["success"].dtype == bool and not z["success"]
    with np.load(out / f"{gone}.manip.npz", allow_pickle=False) as z:
        assert bool(z["success"]) is True

    # A re-record drops the second episode; files not of the exporter's names stay. A bare <id>.npz
    # beside the dropped id's <id>.windows.json is the single-stream exporter's pair and goes too;
    # a bare npz without its windows.json cannot be told from a user's file and is left.
    mf.write_text(json.dumps(rows[0]) + "\n")
    others = ["notes.txt", "other.npz", f"{gone}.manip.npz.bak", f".{gone}.manip.partial.npz"]
    for name in others:
        (out / name).write_text("not an export")
    (out / f"{gone}.nav.npz").write_text("stale nav")
    np.savez(out / f"{gone}.npz", stream="manip")  # as the first exporter wrote it, with gone.windows.json
    with caplog.at_level(logging.WARNING, logger="uniwam_sim.datagen.export"):
        paths = export_npz(d, out)
    assert [p.name for p in paths] == [f"{keep}.manip.npz"]
    assert sorted(p.name for p in out.iterdir()) == sorted([f"{keep}.manip.npz", f"{keep}.windows.json", *others])
    assert "removed 4 stale file(s)" in caplog.text
    assert all(f"{gone}{s}" in caplog.text for s in (".manip.npz", ".nav.npz", ".windows.json", ".npz"))
    (out / "other.npz").unlink()  # the loader reads every *.npz: leave only episodes
    src = from_directory(str(out))
    assert len(src) == 1 and src[0]["stream"] == "manip" and not src[0]["success"]  # extra key: validated fine

    rows[0]["success"] = "no"
    mf.write_text(json.dumps(rows[0]) + "\n")
    with pytest.raises(ExportError, match="success must be true or false, got 'no'"):
        export_npz(d, out)
