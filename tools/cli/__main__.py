"""``python -m tools.cli``: the ``pitchloop`` command, as the demo and the tests start its children."""

import sys

from tools.cli import main

sys.exit(main())
