#!/usr/bin/env bash
# Make sure a headless OpenGL backend for MuJoCo's renderer is present (Mesa EGL, software).
# Installs Debian's packages when they are missing and we may (root with apt-get); otherwise says
# what to install. Rendering is an optional extra, so a missing backend is reported, not fatal.
set -u
if ldconfig -p 2>/dev/null | grep -q "libEGL_mesa.so"; then
  exit 0
fi
pkgs="libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6"
if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
  echo "ensure-gl: installing $pkgs"
  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $pkgs) >/dev/null 2>&1 \
    || echo "ensure-gl: apt-get failed; rendering tests will fail" >&2
else
  echo "ensure-gl: no headless OpenGL found; install: sudo apt-get install $pkgs" >&2
fi
exit 0
