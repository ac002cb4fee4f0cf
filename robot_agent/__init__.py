"""mrcf robot agent: the sans-I/O coordination core (`robot_agent.core`) and its drivers.

Drivers: `robot_agent.sim` runs a whole team in one deterministic process.
"""
