#!/usr/bin/env bash
# Set up recovlm on a fresh machine: the renderer's system libraries (when missing), a virtual
# environment in .venv with the package installed, and the robot assets in the user cache.
# Idempotent: a second run only checks. Usage: scripts/setup.sh [EXTRAS]   (e.g. "dev,hf")
set -euo pipefail
cd "$(dirname "$0")/.."
extras=${1:-}

have_lib() { ldconfig -p 2>/dev/null | grep -q "$1"; }
if ! have_lib libEGL.so.1 || ! have_lib libOSMesa; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup: installing Mesa EGL/OSMesa for offscreen rendering"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6 >/dev/null
  else
    echo "setup: warning: Mesa EGL/OSMesa not found and cannot install as non-root;" \
         "install libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6" >&2
  fi
fi

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -c 'import sys; assert sys.version_info >= (3, 11), "recovlm needs Python 3.11+"'
  "$PY" -m venv .venv
fi
stamp=".venv/.recovlm-installed-${extras:-core}"
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  spec="."
  [ -n "$extras" ] && spec=".[${extras}]"
  .venv/bin/python -m pip install --quiet --disable-pip-version-check -e "$spec"
  case ",$extras," in
    # openpi-client pins numpy<2, which MuJoCo's numpy 2 cannot meet; its wire format
    # (msgpack_numpy) runs on numpy 2 with the [openpi] extra's msgpack and websockets
    *,openpi,*) .venv/bin/python -m pip install --quiet --disable-pip-version-check \
                  --no-deps "openpi-client==0.1.2" ;;
  esac
  touch "$stamp"
fi
.venv/bin/recovlm fetch-assets >/dev/null
