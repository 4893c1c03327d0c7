#!/bin/sh
# Usage: underlay_has.sh PACKAGE [PREFIX...]
# Exit 0 when one of the ament prefixes (the PREFIX arguments, else those of AMENT_PREFIX_PATH) has
# PACKAGE in its ament index, 1 when none has. The workspace build uses it to skip its own copy of a
# package the underlay already provides (ros2_ws/src/tf2_msgs is for ROS installs without it), so
# give underlay prefixes only, not the workspace's own install. POSIX sh: runs in Docker RUN lines.
set -eu
if [ $# -lt 1 ]; then
  echo "usage: $0 PACKAGE [PREFIX...]" >&2
  exit 2
fi
pkg=$1
shift
if [ $# -eq 0 ]; then
  set -f
  old_ifs=$IFS
  IFS=:
  # shellcheck disable=SC2086  # split on ':' on purpose
  set -- ${AMENT_PREFIX_PATH:-}
  IFS=$old_ifs
  set +f
fi
for prefix in "$@"; do
  if [ -n "$prefix" ] && [ -e "$prefix/share/ament_index/resource_index/packages/$pkg" ]; then
    exit 0
  fi
done
exit 1
