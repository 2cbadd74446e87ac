#!/usr/bin/env bash
# Installs everything mcfx needs on a fresh Debian/Ubuntu machine into ./.venv (idempotent).
set -euo pipefail
cd "$(dirname "$0")/.."

# System libraries for headless OpenGL (moderngl EGL on Mesa llvmpipe).
need_apt=()
for pkg in libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need_apt+=("$pkg")
done
if [ ${#need_apt[@]} -gt 0 ]; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update
  $SUDO apt-get install -y --no-install-recommends "${need_apt[@]}"
fi

# Headless Chromium: the report test opens `mcfx report`'s page in a real browser (skipped without one).
if ! command -v chromium >/dev/null 2>&1 && ! command -v chromium-browser >/dev/null 2>&1; then
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  { $SUDO apt-get install -y --no-install-recommends chromium || { $SUDO apt-get update && \
    $SUDO apt-get install -y --no-install-recommends chromium; }; } >/dev/null 2>&1 \
    || echo "note: chromium not installed; the report's browser test will be skipped" >&2
fi

PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
. .venv/bin/activate
stamp=.venv/.mcfx-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ scripts/setup.sh -nt "$stamp" ]; then
  pip install -q --upgrade pip
  # torch is pinned in pyproject (torch==2.13.0: the CPU build; an unpinned torch pulls a CUDA build).
  pip install -q -e '.[test,handoff,report,tum]'  # tum: h5py, to read the authors' TUM hdf5 files
  # People detector (optional, offline weights inside the wheel). It declares numpy<2 but works with
  # numpy 2, so it is installed without its declared dependencies, plus the ones it really needs.
  pip install -q --no-deps mediapipe==0.10.21 || echo "note: mediapipe not installed; people masks will come from mattes/motion only" >&2
  pip install -q absl-py attrs flatbuffers 'protobuf>=4.25.3,<5' matplotlib || true
  # Ray for `mcfx batch --ray` (an optional extra, installed here so the tests run a real local cluster)
  pip install -q -e '.[ray]' || echo "note: ray not installed; the Ray batch test will be skipped" >&2
  touch "$stamp"
fi
