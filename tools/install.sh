#!/usr/bin/env bash
# Install wiper_sim on a fresh Debian/Ubuntu machine (or a CI runner) into the project's virtual environment .venv.
#
# Debian 12 and Ubuntu 23.04+ mark the system Python as externally managed (PEP 668) and a minimal image has neither
# pip nor venv, so the package always goes into .venv/ beside this checkout: run it as .venv/bin/wiper-sim and test it
# with .venv/bin/python -m pytest. System packages (with apt, as root): the EGL/Mesa libraries for offscreen rendering
# and python3-venv when the interpreter cannot make a venv. PYTHON=/path/to/python3 picks another interpreter.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
python="${PYTHON:-python3}"
venv="${here}/.venv"

say() { echo "install.sh: $*" >&2; }

command -v "$python" >/dev/null || { say "no '$python' on PATH: install Python >= 3.11 (Debian: apt-get install python3)"; exit 1; }
"$python" -c 'import sys; sys.exit(sys.version_info < (3, 11))' ||
  { say "$("$python" --version 2>&1) is too old: wiper_sim needs Python >= 3.11"; exit 1; }

apt_packages=()
for lib in libEGL.so.1 libEGL_mesa.so.0 libGL.so.1; do
  ldconfig -p 2>/dev/null | grep -q "$lib" || { apt_packages+=(libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri libgles2); break; }
done
# A venv with pip needs the venv module and ensurepip (Debian ships both in python3.X-venv).
if [ ! -x "${venv}/bin/python" ] && ! "$python" -c 'import venv, ensurepip' >/dev/null 2>&1; then
  apt_packages+=("python$("$python" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')-venv")
fi
if [ ${#apt_packages[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    say "apt-get install ${apt_packages[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq --no-install-recommends "${apt_packages[@]}" >/dev/null
  else
    say "needs the system packages ${apt_packages[*]}: run this as root, or install them, then run it again"
    exit 1
  fi
fi

if [ ! -x "${venv}/bin/python" ]; then
  say "creating the virtual environment ${venv}"
  "$python" -m venv "$venv"
fi
say "installing wiper_sim with its dev, hardware and cluster extras into ${venv}"
"${venv}/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade pip
"${venv}/bin/python" -m pip install --quiet --disable-pip-version-check -e "${here}[dev,hardware,cluster]"
# The per-step physics (and its native steps), the pad's contact read, the ink's removal, the webcam's photometric
# pass, the grain fit's inner loop and the cross's angle search are compiled by numba into its cache beside the
# modules: done here once, so that the first trial does not spend its first seconds on it.
say "compiling the per-step code (numba, once)"
"${venv}/bin/python" -c "from wiper_sim.sim import contact_kernels, ink_kernels, native_steps, step_kernels, webcam_kernels
from wiper_sim.perception import offset_histogram, plane_transfer
step_kernels.warm_up(); native_steps.warm_up(); contact_kernels.warm_up(); ink_kernels.warm_up()
webcam_kernels.warm_up(); plane_transfer.warm_up(); offset_histogram.warm_up()"
say "done: ${venv}/bin/wiper-sim run scenarios/paper_mirror.yaml --out runs/first"
