"""``python -m icpslam.cli``: the icpslam command."""

import sys

from icpslam.cli.main import main

sys.exit(main())
