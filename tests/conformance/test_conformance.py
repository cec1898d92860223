"""The conformance suite: every case of cases.py on zfleet processes and on CycloneDDS processes.

The DDS column is skipped, with the reason printed, only when cyclonedds cannot be imported.
``python -m tests.conformance.table`` runs the same cases and writes docs/QOS.md's table.
"""

from __future__ import annotations

import pytest

from .cases import CASES
from .driver import DRIVERS, Driver, dds_unavailable
from .runner import run_case

pytestmark = [pytest.mark.system, pytest.mark.serial]  # deadlines, lifespans, slow readers


# One xdist group per column: `make test` runs the two columns side by side on two workers
# (each case mostly waits: settle, lifespans, deadlines), never two DDS cases at once (their
# domain ids are per process, and two workers could pick the same one).
@pytest.fixture(
    scope="module",
    params=[
        pytest.param(b, marks=pytest.mark.xdist_group(f"conformance-{b}"))
        for b in ("zfleet", "dds")
    ],
)
def driver(request):
    if request.param == "dds":
        why = dds_unavailable()
        if why:
            print(f"skipping the CycloneDDS column: {why}")
            pytest.skip(why)
    drv: Driver = DRIVERS[request.param]()
    yield drv
    drv.close()


# Known differences that make a zfleet case fail, with the reason (docs/QOS.md, Limits).
KNOWN = {
    # A race inside zenoh-ext's advanced subscriber (docs/QOS.md, Limits): the case passes
    # most runs (an XPASS), so the marker is not strict.
    ("zfleet", "Durability_17"): "a late joiner of a publishing writer can miss the history "
    "(zenoh-ext: a live sample between the end of the global and "
    "of the per-writer history query is delivered first)",
}


@pytest.mark.timeout(240)
@pytest.mark.parametrize("name", list(CASES))
def test_case(driver, name, request):
    if (driver.backend, name) in KNOWN:
        request.applymarker(pytest.mark.xfail(reason=KNOWN[(driver.backend, name)], strict=False))
    out, seconds = run_case(driver, name)
    print(f"{driver.name} {name}: {out.verdict} ({out.detail}) in {seconds:.1f} s")
    assert out.ok, f"{name} on {driver.name}: {out.verdict}: {out.detail}"
