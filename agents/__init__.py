"""zfleet.agents: agent processes, flocking (paper Sec. 3.2), controllers (Sec. 3.1), outer loops.

Never imports zfleet.world: an agent must run against real hardware publishing the same topics.
"""
