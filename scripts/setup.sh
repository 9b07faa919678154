#!/usr/bin/env bash
# Set up a fresh Debian 12 machine for symfactor: the system libraries for offscreen VTK (EGL)
# and Qt under Xvfb, then symfactor itself with its app and test extras, editable.
# Safe to run again: it installs only what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."

APT_PACKAGES=(
  # offscreen VTK through EGL (Mesa llvmpipe), no X server needed
  libegl1 libegl-mesa0 libgl1-mesa-dri
  # Qt windows under Xvfb (the viewer and its tests)
  xvfb xauth libgl1 libglx-mesa0 libfontconfig1 libdbus-1-3 libglib2.0-0
  libxkbcommon0 libxkbcommon-x11-0 libxcb-cursor0 libxcb-icccm4 libxcb-image0 libxcb-keysyms1
  libxcb-randr0 libxcb-render-util0 libxcb-shape0 libxcb-xfixes0 libxcb-xkb1 libxcb-sync1
  libxcb-shm0 libxcb-util1 libx11-xcb1
  # CHOLMOD headers for the optional scikit-sparse accelerator
  libsuitesparse-dev
)

missing=()
if command -v dpkg-query >/dev/null 2>&1; then
  for p in "${APT_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
fi
if [ ${#missing[@]} -gt 0 ]; then
  SUDO=""
  if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1; then SUDO="sudo"; else
      echo "setup: need root to install: ${missing[*]}" >&2; exit 1; fi
  fi
  echo "setup: installing system packages: ${missing[*]}"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

PY=${PYTHON:-python3}
echo "setup: installing symfactor with the app and test extras ($($PY --version))"
PIP_ROOT_USER_ACTION=ignore $PY -m pip install -q --disable-pip-version-check -e ".[app,test]"
# Optional: CHOLMOD makes the per-mesh Laplacian symmetrisation faster; scipy is the fallback.
PIP_ROOT_USER_ACTION=ignore $PY -m pip install -q --disable-pip-version-check "scikit-sparse>=0.4.16,<0.5" \
  || echo "setup: scikit-sparse did not build; symmetrisation falls back to scipy (slower, same results)"
# the app/ folder installs as the package symfactor_app; check the install from outside the checkout
(cd / && $PY -c "import symfactor_core, symfactor_app, symfactor_core.datasets as d; d.load_dataset('ict_head')") >/dev/null
command -v pyenv >/dev/null 2>&1 && pyenv rehash || true
echo "setup: done"
