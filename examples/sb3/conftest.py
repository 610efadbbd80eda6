"""The sb3 example's tests need torch and stable-baselines3, which only the sb3 venv has
(``examples/sb3/make_venv.sh ./swarm test examples/sb3/tests``; .ci/run runs them there).
The lab's own suite does not collect them, rather than report them skipped."""

from importlib.util import find_spec
from pathlib import Path

import pytest

collect_ignore = [] if find_spec("stable_baselines3") else ["tests"]


@pytest.fixture(autouse=True)
def _sb3_logs_in_tmp_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A plain SB3 model's logger makes a folder per learn() (in /tmp unless SB3_LOGDIR
    says where): the tests' plain models make theirs in the test's tmp_path."""
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path / "sb3-logs"))
