"""zfleet.launch: scenario schema and built-ins, launcher / supervisor, CLI, reports."""
