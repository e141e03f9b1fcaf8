"""A team over the network: `fleetslam node` (one process per robot, Zenoh pub/sub).

- wire.py    key expressions, payloads, and the checks every received payload passes
- store.py   a robot's log in the node's data folder: append-only, fsynced in batches, torn tail dropped
- source.py  where a node's own records come from (a replayed log or bag; a live driver plugs in here)
- node.py    the node: publish, subscribe, catch up from teammates, the incremental team filter, outputs
"""
