"""``python -m tools.cli``: the ``haptics`` command."""

import sys

from tools.cli import main

sys.exit(main())
