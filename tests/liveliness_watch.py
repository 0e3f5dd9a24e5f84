"""``python tests/liveliness_watch.py ENDPOINT KEY SECONDS``: one JSON line per liveliness change
of KEY seen through the router at ENDPOINT, ``{"t": <monotonic s>, "key": ..., "alive": bool}``,
for SECONDS (run inside a namespace host by the link-cut test; every host shares one monotonic
clock)."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from net import ZenohBus, ZenohConfig  # noqa: E402


def main(endpoint: str, key: str, seconds: float) -> int:
    with ZenohBus(ZenohConfig(mode="client", connect=(endpoint,), lease_s=1.0)) as bus:
        watch = bus.watch_liveliness(key)
        print(json.dumps({"t": time.monotonic(), "state": "watching"}), flush=True)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            for k, alive in watch.drain():
                print(json.dumps({"t": time.monotonic(), "key": k, "alive": alive}), flush=True)
            time.sleep(0.005)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2], float(sys.argv[3])))
