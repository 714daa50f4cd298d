#!/usr/bin/env bash
# The one install list for this project. Both README commands and .ci/run call it.
# Debian 12 packages only; safe to rerun (apt is a no-op when all is present).
set -euo pipefail
PKGS=(
  build-essential cmake pkg-config git
  pocl-opencl-icd ocl-icd-opencl-dev opencl-headers clinfo
  libopenimageio-dev openimageio-tools libopenexr-dev
  libopencv-dev libceres-dev
  libgtest-dev
  nlohmann-json3-dev
  python3 python3-venv python3-pip python3-numpy python3-matplotlib
)
# PyPI packages, installed into .venv (system site packages visible, so
# Debian's numpy and matplotlib are used): the Mitsuba 3 cross-check.
PY_PKGS=(mitsuba==3.9.1)
missing=()
for p in "${PKGS[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "deps: installing ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
else
  echo "deps: all ${#PKGS[@]} packages present"
fi

# Python tools in a venv beside the checkout (Debian 12's python is "externally managed")
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
if [ ! -x "$VENV/bin/python" ]; then
  /usr/bin/python3 -m venv --system-site-packages "$VENV"
fi
if ! "$VENV/bin/python" -c "import mitsuba" 2>/dev/null; then
  echo "deps: pip installing ${PY_PKGS[*]} into .venv"
  "$VENV/bin/python" -m pip install -q --disable-pip-version-check "${PY_PKGS[@]}"
fi
