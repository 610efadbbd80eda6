import sys

from robot_agent.main import main

sys.exit(main())
