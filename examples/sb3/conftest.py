"""The sb3 example's tests need torch and stable-baselines3, which only the sb3 venv has
(``examples/sb3/make_venv.sh ./swarm test examples/sb3/tests``; .ci/run runs them there).
The lab's own suite does not collect them, rather than report them skipped."""

from importlib.util import find_spec

collect_ignore = [] if find_spec("stable_baselines3") else ["tests"]
