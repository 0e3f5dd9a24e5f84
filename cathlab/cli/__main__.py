"""``python -m cathlab.cli`` is the ``cathlab`` command."""

import sys

from cathlab.cli import main

sys.exit(main())
