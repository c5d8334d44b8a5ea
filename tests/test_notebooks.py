"""The ablation notebooks (notebooks/*.ipynb) run headless in their tiny setting.

Each notebook is executed with nbclient on a python3 kernel of this interpreter (the venv), with
UNIWAM_NB_SETTING=tiny and one cache for all three, so the tiny datasets, the UniWAM-Base run and
the reference rows are made once. About 4-5 minutes on a 2-core CPU for the three.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ("stream_ablations", "mapbench_ablations", "data_scaling")  # stream first: it trains UniWAM-Base

nbformat = pytest.importorskip("nbformat")


def test_notebooks_match_their_generator():
    r = subprocess.run([sys.executable, str(ROOT / "notebooks" / "_build.py"), "--check"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    for name in NOTEBOOKS:
        nb = nbformat.read(ROOT / "notebooks" / f"{name}.ipynb", as_version=4)
        nbformat.validate(nb)
        tagged = [c for c in nb.cells if "parameters" in c.metadata.get("tags", [])]
        assert len(tagged) == 1 and 'SETTING = "tiny"' in tagged[0].source
        assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code")  # committed clean


@pytest.fixture(scope="session")
def nb_env(tmp_path_factory):
    """Environment for the kernels: tiny setting, a shared cache with the tiny datasets made once,
    and a python3 kernelspec pinned to this interpreter."""
    pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    from uniwam_policy.experiments import prepare_tiny_data

    root = tmp_path_factory.mktemp("notebooks")
    spec = root / "jupyter" / "kernels" / "python3"
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({
        "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
        "display_name": "Python 3 (uniwam-sim venv)", "language": "python"}))
    prepare_tiny_data(root / "cache" / "data")
    env = {"UNIWAM_NB_SETTING": "tiny", "UNIWAM_NB_CACHE": str(root / "cache"), "UNIWAM_NB_OUT": str(root / "out"),
           "JUPYTER_PATH": str(root / "jupyter"), "MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl",
           "OMP_NUM_THREADS": "1", "PYDEVD_DISABLE_FILE_VALIDATION": "1"}
    old = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    yield root
    for k, v in old.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


@pytest.mark.slow
@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_runs_in_tiny_setting(name, nb_env):
    from nbclient import NotebookClient

    nb = nbformat.read(ROOT / "notebooks" / f"{name}.ipynb", as_version=4)
    NotebookClient(nb, timeout=1200, kernel_name="python3", allow_errors=False,
                   resources={"metadata": {"path": str(nb_env)}}).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    markdown = "\n".join(o.data["text/markdown"] for o in outputs if "text/markdown" in o.get("data", {}))
    assert "| Arm |" in markdown and "E_pos Overall" in markdown and "E_head Overall" in markdown
    assert "meaningless" in markdown and "setting `tiny`" in markdown
    pngs = [o.data["image/png"] for o in outputs if "image/png" in o.get("data", {})]
    assert pngs and len(pngs[0]) > 1000
    res = json.loads((nb_env / "out" / name / "results.json").read_text())
    assert res["setting"] == "tiny" and res["rows"]
    bad = [(r["label"], r["note"]) for r in res["rows"] if r["status"] == "error"]
    assert not bad, bad
    assert any(r["kind"] == "train" and r["status"] == "ok" for r in res["rows"])
    if name == "stream_ablations":
        assert "SR (95% CI)" in markdown  # mobile-manipulation tasks score success


@pytest.mark.slow
def test_tiny_data_splits_are_disjoint_and_export_at_canvas_size(nb_env, tmp_path):
    import numpy as np
    from uniwam_policy.experiments import export_bench_split, prepare_tiny_data

    d = prepare_tiny_data(nb_env / "cache" / "data")  # cached by the fixture: returns at once
    names = {k: {p.name for p in Path(d[k]).glob("*.npz")} for k in ("bench_train", "bench_eval", "mapdata_rest")}
    assert all(names.values())
    assert not (names["bench_train"] & names["bench_eval"]) and not (names["mapdata_rest"] & (names["bench_train"] | names["bench_eval"]))
    assert any(Path(d["demos_npz"]).glob("*.npz"))
    out = export_bench_split(d["mapdata"], d["bench"], tmp_path, canvas_hw=(80, 96))
    with np.load(next(Path(out["bench_train"]).glob("*.npz"))) as z:
        assert z["frames"].shape[1:] == (80, 96, 3) and str(z["stream"]) == "nav"
