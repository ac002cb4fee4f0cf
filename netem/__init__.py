"""mrcf fault injection: the agents' message-drop layer and the fault-injector service.

Planned in the deployment issue; the simulator's loss model is robot_agent/sim/network.py.
"""
