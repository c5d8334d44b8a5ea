"""Import the repo's scripts that are no package modules (benchmarks/, scripts/) by path."""

import importlib.util
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def load_repo_script(relpath: str):
    spec = importlib.util.spec_from_file_location(Path(relpath).stem, REPO / relpath)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
