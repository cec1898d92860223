"""zfleet benchmarks: ``python -m bench`` (or ``make bench``) runs every part, prints every
target's verdict and regenerates docs/BENCHMARKS.md whole (bench/__main__.py: the parts;
bench/report.py: the targets and the document). See docs/BENCHMARKS.md for what is measured
and how."""
