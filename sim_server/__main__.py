import sys

from sim_server.main import main

sys.exit(main())
