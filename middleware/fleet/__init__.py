"""zfleet.middleware.fleet."""
