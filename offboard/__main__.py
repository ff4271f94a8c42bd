"""``python -m offboard`` = the ``offboard`` console script (imports ``offboard.cli.main`` as a
module, so its exception classes are the ones ``main`` catches)."""

import sys

from offboard.cli.main import main

sys.exit(main())
