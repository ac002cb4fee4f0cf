"""mrcf fault injection: the agents' message-fault layer and the fault-injector service.

- `rules.py`: the rule model (drop, delay, partition, kill) and its semantics.
- `drop.py`: the layer inside every agent that applies the published rules per message.
- The service, `python -m netem` (see netem/README.md): `main.py` builds the FastAPI app,
  `api/` holds one router per resource, `service.py` owns the Zenoh session and loop,
  `injector.py` the state (rules, versions, agents, kills, schedule), `killer.py` the
  SIGKILL-or-KillOrder decision, `schedule.py` the `--schedule` file, `schemas.py` the
  REST bodies, `packet.py` the optional packet-level backends (tc netem, nftables).

The simulator's loss model is robot_agent/sim/network.py.
"""
