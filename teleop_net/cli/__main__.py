"""``python -m teleop_net.cli ...`` = ``teleop-net ...`` (how the launcher starts each role)."""

import sys

from .commands import main

sys.exit(main())
