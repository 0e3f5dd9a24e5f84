"""``python -m tuner``: the same as ``cathlab tuner`` (an entry-point shim, the one place a node
package reaches into the ``cathlab`` face, which owns scenario loading)."""

import sys

from cathlab.cli import main

sys.exit(main(["tuner", *sys.argv[1:]]))
