"""zfleet.middleware.dds."""
