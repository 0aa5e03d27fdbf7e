#!/usr/bin/env bash
# Idempotent set-up: system library for Open3D, .venv with the pinned requirements, and this project installed
# editable without dependencies (the `oneshot` command in .venv/bin). Fast when nothing changed (a stamp holds
# the hash of requirements.txt, pyproject.toml and this script).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
VENV=.venv
STAMP=$VENV/.setup-stamp
want=$(sha256sum requirements.txt pyproject.toml scripts/setup.sh | sha256sum | cut -c1-16)

if ! ldconfig -p 2>/dev/null | grep -q "libusb-1.0.so.0"; then
  if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null; then
    echo "setup: installing libusb-1.0-0 (needed by Open3D) with apt-get"
    (apt-get install -y -qq libusb-1.0-0 >/dev/null 2>&1 || { apt-get update -qq && apt-get install -y -qq libusb-1.0-0 >/dev/null; })
  else
    echo "setup: Open3D needs the system library libusb-1.0-0; install it (e.g. sudo apt-get install libusb-1.0-0)" >&2
    exit 1
  fi
fi

if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$want" ] && [ -x "$VENV/bin/python" ] && [ -x "$VENV/bin/oneshot" ]; then
  exit 0
fi
echo "setup: creating $VENV and installing pinned requirements (a few minutes the first time)"
[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
"$VENV/bin/pip" install -q --disable-pip-version-check --progress-bar off -r requirements.txt
"$VENV/bin/pip" install -q --disable-pip-version-check --progress-bar off --no-deps fastsst==0.0.4
# the package itself, editable; --no-deps keeps the CPU torch of requirements.txt (pyproject's pins are the same)
"$VENV/bin/pip" install -q --disable-pip-version-check --progress-bar off --no-deps -e .
"$VENV/bin/python" -c "import open3d, pybullet, torch, cv2, trimesh" >/dev/null
echo "$want" > "$STAMP"
echo "setup: done"
