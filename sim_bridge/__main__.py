"""``python -m sim_bridge``: the bundled vehicle (see ``sim_bridge.cli``)."""

import sys

from sim_bridge.cli import main

sys.exit(main())
