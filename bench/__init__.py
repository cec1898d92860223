"""zfleet benchmarks: ``python -m bench`` (or ``make bench``) prints a table and writes
docs/BENCHMARKS.md. See docs/BENCHMARKS.md for what is measured and how."""
