"""``python -m slave``: the same as ``cathlab slave`` (an entry-point shim, the one place a node
package reaches into the ``cathlab`` face, which owns scenario loading)."""

import sys

from cathlab.cli import main

sys.exit(main(["slave", *sys.argv[1:]]))
