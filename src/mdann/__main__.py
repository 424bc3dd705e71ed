"""``python -m mdann``: the same command line as ``mdann``."""

import sys

from mdann.cli import main

sys.exit(main())
