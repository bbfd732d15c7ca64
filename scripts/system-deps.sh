#!/usr/bin/env bash
# Install system packages (Debian/Ubuntu): the libraries Open3D needs, ROS 1 for
# sslnbv.ros; or say how to.
set -u
missing=()
for pkg in "$@"; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
[ ${#missing[@]} -eq 0 ] && exit 0
if ! command -v apt-get >/dev/null 2>&1; then
  echo "sslnbv: please install these system packages (or your system's equivalents; for ROS see docs/robot.md): ${missing[*]}" >&2
  exit 0
fi
if [ "$(id -u)" -eq 0 ]; then
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null \
    || echo "sslnbv: apt-get could not install ${missing[*]} (for ROS see docs/robot.md)" >&2
else
  echo "sslnbv: run once: sudo apt-get install -y ${missing[*]}" >&2
fi
