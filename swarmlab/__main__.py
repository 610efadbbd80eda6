"""`python -m swarmlab` = `./swarm` once the venv exists."""

import sys

from swarmlab.cli import main

sys.exit(main(sys.argv[1:]))
