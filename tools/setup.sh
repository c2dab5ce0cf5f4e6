#!/usr/bin/env bash
# Idempotent set-up: system GL libraries for headless MuJoCo, a virtual environment at .venv/,
# torch (pinned), and this package with its dependencies. Fast when already done.
set -euo pipefail
cd "$(dirname "$0")/.."

gl_packages="libegl1 libgl1-mesa-dri"
if ! ldconfig -p 2>/dev/null | grep -q 'libEGL.so.1' \
   || ! ls /usr/lib/*/dri/swrast_dri.so /usr/lib/*/dri/*_dri.so >/dev/null 2>&1; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup: installing GL libraries for headless rendering: $gl_packages" >&2
    DEBIAN_FRONTEND=noninteractive apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $gl_packages >/dev/null
  else
    echo "setup: headless MuJoCo rendering needs the system packages '$gl_packages' (Debian/Ubuntu names); install them as root, or set MUJOCO_GL to a backend you have" >&2
  fi
fi

python=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$python" -m venv .venv

stamp=.venv/.simsr-installed
want=$(cat pyproject.toml | sha256sum | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  .venv/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
  # torch first, pinned: on CPU machines here this is a local CPU build; elsewhere PyPI's build for the platform.
  .venv/bin/python -m pip install -q torch==2.13.0
  .venv/bin/python -m pip install -q -e '.[dev]'
  echo "$want" > "$stamp"
fi
