"""What the router's reader isolation costs (issue 18; middleware/fleet/isolation.py).

``python -m bench.isolation [N]``: one in-process router, a fleet publisher and subscriber
(sessions with the ids the rules name), with and without a subscriber outside the fleet.
N BLOCK puts of a 200-byte payload, timed until the fleet subscriber has all of them, through
a plain router and through one with the ``qos/network`` overwrites (every message the router
forwards then passes two egress rules per link). Alternated, best of 3 each; prints msg/s and
the ratio isolated / plain measured in the same run.
"""

from __future__ import annotations

import sys
import threading
import time

import zenoh

from zfleet.middleware.dds.session import open_router, open_session
from zfleet.middleware.fleet.isolation import fleet_zid, new_seed, router_overrides


def rate(isolated: bool, n: int, outsider: bool) -> float:
    """Messages per second from the fleet publisher to the fleet subscriber (``outsider``: with
    a subscriber outside the fleet, a Python callback that keeps up as well as it can)."""
    seed = new_seed()
    router, eps = open_router(
        overrides=router_overrides(seed, ["pub", "sub"]) if isolated else None
    )
    pub = open_session("client", connect=eps, overrides={"id": fleet_zid(seed, "pub")})
    sub = open_session("client", connect=eps, overrides={"id": fleet_zid(seed, "sub")})
    outside = open_session("client", connect=eps)
    try:
        done = threading.Event()
        count = [0]

        def on_sample(_s: zenoh.Sample) -> None:
            count[0] += 1
            if count[0] == n:
                done.set()

        sub.declare_subscriber("bench/iso/**", on_sample)
        if outsider:
            outside.declare_subscriber("bench/iso/**", lambda _s: None)
        p = pub.declare_publisher("bench/iso/x", congestion_control=zenoh.CongestionControl.BLOCK)
        payload = b"x" * 200
        time.sleep(0.5)  # the subscriptions have reached the router
        t0 = time.perf_counter()
        for _ in range(n):
            p.put(payload)
        if not done.wait(60):
            raise RuntimeError(f"fleet subscriber got {count[0]} of {n}")
        return n / (time.perf_counter() - t0)
    finally:
        for s in (pub, sub, outside, router):
            s.close()


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    n = int(args[0]) if args else 50_000
    for outsider in (False, True):
        plain: list[float] = []
        iso: list[float] = []
        for _ in range(3):
            plain.append(rate(False, n, outsider))
            iso.append(rate(True, n, outsider))
        what = "with a reader outside the fleet" if outsider else "fleet only (the rules' cost)"
        print(
            f"{n} BLOCK puts of 200 B, {what}, best of 3: plain {max(plain):,.0f} msg/s, "
            f"isolated {max(iso):,.0f} msg/s, isolated / plain {max(iso) / max(plain):.2f}x"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
