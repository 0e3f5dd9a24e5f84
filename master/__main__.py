"""``python -m master``: the same as ``cathlab master`` (an entry-point shim, the one place a node
package reaches into the ``cathlab`` face, which owns scenario loading)."""

import sys

from cathlab.cli import main

sys.exit(main(["master", *sys.argv[1:]]))
