"""``python -m flexbridge.tools``: the same as the ``flexbridge`` command."""

import sys

from flexbridge.tools.cli import main

sys.exit(main())
