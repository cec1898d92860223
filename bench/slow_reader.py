"""Issue 19's slow-reader test at full size: 100k samples, reader 0.5 ms per sample.

``python -m bench.slow_reader [--n 100000] [--runs 3] [--backends zfleet dds]``: a RELIABLE +
KEEP_ALL (`control` profile) writer through a `zfleet router` (zfleet) or brokerless
(CycloneDDS), the same conformance case as tests/conformance (``SlowReader``, which runs a
smaller count). Prints, per run: received, order, sample_lost, writer errors, longest put,
wall time; then whether every sample was accounted for.
"""

from __future__ import annotations

import argparse
import time

from tests.conformance.cases import slow_reader
from tests.conformance.driver import DRIVERS, dds_unavailable


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--backends", nargs="*", default=["zfleet", "dds"], choices=list(DRIVERS))
    args = ap.parse_args(argv)
    for backend in args.backends:
        if backend == "dds" and (why := dds_unavailable()):
            print(f"dds: skipped ({why})")
            continue
        for run in range(1, args.runs + 1):
            drv = DRIVERS[backend]()
            drv.reset(f"SlowReader{run}")
            t0 = time.monotonic()
            try:
                out = slow_reader(drv, args.n)
            finally:
                drv.close()
            print(
                f"{drv.name:10} run {run}: {out.verdict}: {out.detail}; "
                f"{time.monotonic() - t0:.0f} s",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
