#!/usr/bin/env bash
# Set up mapless on a fresh Debian 12 machine: the system libraries for headless EGL rendering (Mesa llvmpipe),
# a virtual environment in .venv with the CPU build of PyTorch, and mapless itself (editable, with test extras).
# Idempotent: a second run installs nothing new.
set -euo pipefail
cd "$(dirname "$0")/.."

apt_packages="libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri"
missing=""
for p in $apt_packages; do
    dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"
done
if [ -n "$missing" ]; then
    echo "install.sh: installing system packages:$missing" >&2
    sudo_cmd=""
    [ "$(id -u)" -ne 0 ] && sudo_cmd="sudo"
    $sudo_cmd apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq --no-install-recommends $missing
fi

python_bin="${PYTHON:-python3.11}"
command -v "$python_bin" >/dev/null 2>&1 || python_bin=python3
if [ ! -x .venv/bin/python ]; then
    "$python_bin" -m venv .venv
fi
# torch first and pinned exactly: the CPU build lies on this machine's disk; an open range would fetch a CUDA build.
.venv/bin/python -m pip install -q --disable-pip-version-check torch==2.13.0
.venv/bin/python -m pip install -q --disable-pip-version-check -e ".[test]"
echo "install.sh: ready (.venv/bin/mapless)" >&2
