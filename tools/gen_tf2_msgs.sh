#!/usr/bin/env bash
# Build tf2_msgs/TFMessage into a virtual environment that got ROS 2 Jazzy from PyPI wheels.
#
# tf2_msgs is not on PyPI; the node needs it to publish /tf (without it the node publishes poses
# only). This generates the message package from tools/tf2_msgs/ with rosidl (pinned in
# requirements.txt) and installs it into the venv prefix. Idempotent: it does nothing when
# `from tf2_msgs.msg import TFMessage` already works (a sourced ROS install, or an earlier run).
#
# usage: tools/gen_tf2_msgs.sh [VENV]     (default: .venv next to this repository's Makefile)
set -euo pipefail

here="$(cd "$(dirname "$0")" && pwd)"
venv="${1:-$here/../.venv}"
if [ ! -x "$venv/bin/python" ]; then
    echo "gen_tf2_msgs: no Python at $venv/bin/python; expected a virtual environment (run 'make venv')" >&2
    exit 1
fi
venv="$(cd "$venv" && pwd)"
python="$venv/bin/python"
src="$here/tf2_msgs"
# The wheels re-exec Python once to set LD_LIBRARY_PATH; do it here for cmake's children too.
export _ROS_WHEELS_BOOTSTRAP_COMPLETE=1
export LD_LIBRARY_PATH="$venv/lib${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
export AMENT_PREFIX_PATH="$venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export PATH="$venv/bin:$PATH"

check="from tf2_msgs.msg import TFMessage; TFMessage.__class__.__import_type_support__(); assert TFMessage._TYPE_SUPPORT"
if (cd / && "$python" -c "$check") 2>/dev/null; then
    echo "gen_tf2_msgs: tf2_msgs is already importable; nothing to do"
    exit 0
fi
for tool in cmake cc c++; do
    if ! command -v "$tool" >/dev/null; then
        # Not fatal: the node runs without TF publishing and says so once.
        echo "gen_tf2_msgs: WARNING: '$tool' not found; tf2_msgs not generated, the node will not publish /tf" >&2
        exit 0
    fi
done

build="$(mktemp -d "${TMPDIR:-/tmp}/tf2_msgs_build.XXXXXX")"
trap 'rm -rf "$build"' EXIT
log="$build/build.log"
echo "gen_tf2_msgs: generating tf2_msgs into $venv (log: $log while it runs)"
if ! {
    cmake -S "$src" -B "$build" -DCMAKE_BUILD_TYPE=Release -DBUILD_TESTING=OFF \
        -DCMAKE_PREFIX_PATH="$venv" -DCMAKE_INSTALL_PREFIX="$venv" -DPython3_EXECUTABLE="$python" &&
    cmake --build "$build" -j "$(nproc)" &&
    cmake --install "$build"
} >"$log" 2>&1; then
    tail -n 40 "$log" >&2
    echo "gen_tf2_msgs: ERROR: building tf2_msgs failed (last lines above); are the rosidl wheels of requirements.txt installed?" >&2
    exit 1
fi
if ! (cd / && "$python" -c "$check"); then
    echo "gen_tf2_msgs: ERROR: tf2_msgs was installed into $venv but does not import" >&2
    exit 1
fi
echo "gen_tf2_msgs: tf2_msgs/TFMessage installed"
