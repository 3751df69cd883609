#!/usr/bin/env bash
# Idempotent set-up, called by `make demo` and `make test`:
#   1. the Debian libraries MuJoCo's EGL renderer and open3d load at run time, when missing;
#   2. .venv with the pinned CPU torch first (an unpinned one would pull a CUDA build);
#   3. the package itself, editable, with its dev tools.
# A stamp of pyproject.toml and this script makes a second run a no-op (well under a second).
set -euo pipefail
cd "$(dirname "$0")/.."

APT_PACKAGES=(libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri libusb-1.0-0)
TORCH="torch==2.13.0"
PYTHON="${PYTHON:-python3.11}"

missing=()
for pkg in "${APT_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
if ((${#missing[@]})); then
  echo "setup: installing Debian packages: ${missing[*]}"
  sudo=""
  [ "$(id -u)" -eq 0 ] || sudo="sudo"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

command -v "$PYTHON" >/dev/null || PYTHON=python3
if [ ! -x .venv/bin/python ]; then
  echo "setup: creating .venv with $("$PYTHON" --version)"
  "$PYTHON" -m venv .venv
fi

stamp=.venv/.twinservo-setup
want="$(cat pyproject.toml scripts/setup.sh | sha256sum | cut -d' ' -f1)"
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  echo "setup: installing $TORCH (CPU) and twinservo[dev] into .venv"
  # pip.conf here lists extra local indexes; their "is ignored" notices are noise.
  pip() { .venv/bin/python -m pip install -q --disable-pip-version-check "$@" \
    2> >(grep -v "is ignored: it is neither a file nor a directory" >&2); }
  pip "$TORCH"
  pip -e ".[dev]"
  echo "$want" >"$stamp"
fi
