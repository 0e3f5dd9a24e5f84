"""``python -m cathlab`` is the ``cathlab`` command."""

import sys

from cathlab.cli import main

sys.exit(main())
