#!/usr/bin/env bash
# The project's environment, as catkin's env.sh gave it:
#   ./env.sh CMD [ARGS...]   run one command inside it
#   source env.sh            set it up in the current shell
# It activates the underlay venv (.venv: ROS 2 Jazzy from PyPI), sets
# AMENT_PREFIX_PATH to it (the wheels never do), and sources the overlay built by
# colcon (install/setup.bash). DDS discovery stays on this machine unless you chose
# otherwise: ROS_AUTOMATIC_DISCOVERY_RANGE defaults to LOCALHOST only when unset.
_piezo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
if [ ! -x "$_piezo_root/.venv/bin/python" ]; then
  echo "env.sh: no underlay at $_piezo_root/.venv; run 'make build' (or 'make test') first" >&2
  # shellcheck disable=SC2317
  return 1 2>/dev/null || exit 1
fi
# shellcheck disable=SC1091
VIRTUAL_ENV_DISABLE_PROMPT=1 source "$_piezo_root/.venv/bin/activate"
case ":${AMENT_PREFIX_PATH:-}:" in
  *":$_piezo_root/.venv:"*) ;;
  *) export AMENT_PREFIX_PATH="$_piezo_root/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;;
esac
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
if [ -f "$_piezo_root/install/setup.bash" ]; then
  # colcon's scripts read unset variables; keep the caller's `set -u` from tripping on them.
  case $- in *u*) _piezo_u=1; set +u ;; *) _piezo_u= ;; esac
  # shellcheck disable=SC1091
  source "$_piezo_root/install/setup.bash"
  [ -n "$_piezo_u" ] && set -u
fi
if [ "${BASH_SOURCE[0]}" = "$0" ]; then
  if [ $# -eq 0 ]; then
    echo "usage: ./env.sh CMD [ARGS...]   or   source env.sh" >&2
    exit 2
  fi
  exec "$@"
fi
unset _piezo_u
