"""zfleet.world: the world server (clock, plant dynamics, environment, obstacles, metrics)."""
