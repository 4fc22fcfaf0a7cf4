"""``python -m mission.relay ARGS``: the same as ``flmpc relay ARGS``."""

import sys

from mission.relay.command import main

sys.exit(main())
