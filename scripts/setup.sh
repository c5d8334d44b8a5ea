#!/usr/bin/env bash
# Set up a fresh machine for uniwam-sim: the Debian GL libraries headless EGL rendering needs,
# a virtual environment in .venv, and the package with its test tools. Safe to re-run.
set -euo pipefail
cd "$(dirname "$0")/.."

missing=()
for lib in libEGL.so.1 libOpenGL.so.0; do
  ldconfig -p 2>/dev/null | grep -q "$lib" || missing+=("$lib")
done
[ -e /usr/lib/x86_64-linux-gnu/dri/swrast_dri.so ] || [ -e /usr/lib/aarch64-linux-gnu/dri/swrast_dri.so ] \
  || ls /usr/lib/*/dri/*swrast* >/dev/null 2>&1 || missing+=("mesa-dri")
if [ ${#missing[@]} -gt 0 ]; then
  echo "[setup] installing EGL/Mesa libraries (missing: ${missing[*]})"
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends libegl1 libgl1-mesa-dri libopengl0
fi

PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --disable-pip-version-check --upgrade pip
# torch first and pinned: on this project's machines 2.13.0 is a local CPU build; a bare
# `torch` would pull a multi-GB CUDA build.
.venv/bin/python -m pip install -q --disable-pip-version-check "torch==2.13.0"
.venv/bin/python -m pip install -q --disable-pip-version-check -e ".[dev,ray,mjx,lerobot]"
# Triton for the fused action step's tests (its CPU interpreter runs the kernels). Only where
# torch brought none: a CUDA build of torch pins its own Triton, which must stay.
.venv/bin/python -c "import triton" 2>/dev/null \
  || .venv/bin/python -m pip install -q --disable-pip-version-check "triton==3.9.0"
# openpi's own client, for the wire-compatibility test. --no-deps: it pins numpy<2, but the
# client module runs on numpy 2 and needs nothing beyond msgpack and websockets.
.venv/bin/python -m pip install -q --disable-pip-version-check --no-deps "openpi-client==0.1.2"
echo "[setup] ready: $(.venv/bin/python -c 'import mujoco, mink, torch; print("mujoco", mujoco.__version__, "| torch", torch.__version__)')"
