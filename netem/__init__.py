"""mrcf fault injection: the fault-injector service, `python -m netem` (see netem/README.md).

- The rule model (drop, delay, partition, kill) and its semantics are protocol:
  `services/protocol/faults.py`. The layer inside every agent that applies the published
  rules per message is `robot_agent/drop.py`.
- `main.py` builds the FastAPI app, `api/` holds one router per resource, `service.py`
  owns the Zenoh session and loop, `injector.py` the state (rules, versions, agents,
  kills, schedule), `killer.py` the SIGKILL-or-KillOrder decision, `schedule.py` the
  `--schedule` file, `schemas.py` the REST bodies, `packet.py` the optional packet-level
  backends (tc netem, nftables).

The simulator's loss model is robot_agent/sim/network.py.
"""
