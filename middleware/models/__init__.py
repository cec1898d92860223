"""zfleet.middleware.models."""
