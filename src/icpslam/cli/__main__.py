"""``python -m icpslam.cli``: the icpslam command."""

import sys

from icpslam.cli import entry

sys.exit(entry())
