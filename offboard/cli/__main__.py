"""``python -m offboard.cli`` = ``python -m offboard`` (the ``offboard`` console script)."""

import sys

from offboard.cli.main import main

sys.exit(main())
