#!/usr/bin/env bash
# The sb3 venv: the lab's venv as `./swarm setup` makes it (the same lock file, so the same
# numpy, gymnasium, numba, ROS 2 wheels, ...) plus torch (the CPU build) and Stable-Baselines3
# pinned in examples/sb3/requirements.txt, and the sb3 and gym_xnes plug-ins installed into a
# learners folder of its own. It is kept apart from .venv because torch is large (the lab
# needs none of it) and PyPI's default torch is a 5 GB CUDA build.
#
#   examples/sb3/make_venv.sh                  make (or update) the venv; a no-op when current
#   examples/sb3/make_venv.sh COMMAND ARGS...  then run COMMAND with the lab's ./swarm using it:
#   examples/sb3/make_venv.sh ./swarm test examples/sb3/tests
#   examples/sb3/make_venv.sh ./swarm repro leaderboard --learners sb3-ppo --robots 1
#
# Where: $SWARM_SB3_VENV, default .venv-sb3 at the root. Current when its stamp matches the
# digest of this script, requirements.txt, the lab's lock, both plug-ins' sources and the
# Python version. The lab's own set-up runs first: the message build (ros2_ws/install) is the
# lab's, shared by both venvs.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
venv="${SWARM_SB3_VENV:-$root/.venv-sb3}"
case "$venv" in /*) ;; *) venv="$PWD/$venv" ;; esac
python="${PYTHON:-python3}"
minor="$("$python" -c 'import sys; print("%d.%d" % sys.version_info[:2])')"
lock="$root/requirements/py$minor.lock"
[ -f "$lock" ] || lock="$root/requirements/direct.txt"
want="$( { cat "$0" "$here/requirements.txt" "$lock";
           find "$here/pyproject.toml" "$here/swarmlab_sb3" "$root/examples/gym_xnes/pyproject.toml" \
                "$root/examples/gym_xnes/swarmlab_gym_xnes" -name '*.py' -o -name '*.toml' |
             LC_ALL=C sort | xargs cat;
           "$python" -c 'import sys; print(sys.version)'; } | sha256sum | cut -d' ' -f1)"
stamp="$venv/.sb3-stamp"
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  start=$SECONDS
  "$root/swarm" setup >&2  # the lab's venv and message build (a no-op when current)
  echo "[sb3] making $venv: the lab's lock ($(basename "$lock")), then torch and SB3" >&2
  # The lab's own venv step (no message build: that is the lab's), with this venv's path.
  SWARM_VENV="$venv" "$python" -c "
import sys
sys.path.insert(0, sys.argv[1])
from swarmlab import toolchain
toolchain._setup_venv(False)
toolchain._setup_metadata()
" "$root" >&2
  "$venv/bin/python" -m pip install -q --disable-pip-version-check \
    -r "$here/requirements.txt" -c "$lock" >&2
  SWARM_VENV="$venv" SWARM_LEARNERS_DIR="$venv/learners" \
    "$root/swarm" learners --install "$here" "$root/examples/gym_xnes" >&2
  echo "$want" > "$stamp"
  echo "[sb3] $venv ready in $((SECONDS - start)) s" >&2
fi
if [ $# -gt 0 ]; then
  export SWARM_VENV="$venv" SWARM_LEARNERS_DIR="$venv/learners"
  exec "$@"
fi
