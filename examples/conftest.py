"""The example plug-ins' own tests run in the lab's suite: each example's package is made
importable from its folder (installing it, which registers its entry point, is what
tests/ros/test_plugins.py does)."""

import os
import sys
from pathlib import Path

# As the lab's suite (tests/conftest.py): a 1 s rival-probe window for the nodes tests start.
os.environ.setdefault("SWARM_DISCOVERY_WINDOW", "1.0")

for folder in sorted(Path(__file__).parent.iterdir()):
    if (folder / "pyproject.toml").is_file() and str(folder) not in sys.path:
        sys.path.insert(0, str(folder))
