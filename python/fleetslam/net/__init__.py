"""A team over the network: `fleetslam node` (one process per robot, Zenoh pub/sub).

- wire.py    key expressions, payloads, and the checks every received payload passes
- store.py   a robot's log in the node's data folder: append-only, fsynced in batches, torn tail dropped
- source.py  where a node's own records come from (a replayed log or bag; a live driver plugs in here)
- node.py    the node: publish, subscribe, catch up from teammates, the incremental team filter, outputs
"""

import socket
from typing import List


class ZenohMissing(ImportError):
    """eclipse-zenoh is not installed (`fleetslam node` needs it)."""


def free_loopback_ports(n: int) -> List[int]:
    """`n` TCP ports free on 127.0.0.1 just now, for a team of nodes on one machine
    (`--listen tcp/127.0.0.1:PORT`); the tests and the load bench use it."""
    socks = [socket.socket() for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()
