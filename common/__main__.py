"""``python -m flexbridge.common``: the same as the ``flexbridge`` command."""

import sys

from flexbridge.common.cli import main

sys.exit(main())
