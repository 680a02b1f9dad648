#!/usr/bin/env bash
# Install wiper_sim and what it needs on a fresh Debian/Ubuntu machine (or a CI runner).
# System: the EGL/Mesa libraries for offscreen rendering. Python: the package with its dev and hardware extras.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
need_apt=0
for lib in libEGL.so.1 libEGL_mesa.so.0 libGL.so.1; do
  ldconfig -p 2>/dev/null | grep -q "$lib" || need_apt=1
done
if [ "$need_apt" = 1 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri libgles2 >/dev/null
  else
    echo "install.sh: offscreen rendering needs EGL and Mesa (Debian: libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri);" \
         "run as root or install them, then run this again" >&2
    exit 1
  fi
fi
python3 -m pip install --quiet --disable-pip-version-check -e "${here}[dev,hardware,cluster]"
