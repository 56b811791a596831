"""``python -m armrl.cli``: the ``armrl`` command."""

import sys

from armrl.cli import main

sys.exit(main())
