"""Zenoh's cost of declaring many liveliness tokens, by key layout (issue 9).

``python -m bench.tokens [N]`` declares N tokens in one standalone session (no network), once
with every key a sibling of the others (``flat/<i>``) and once spread over a tree of 50-way
levels (``deep/<i % 50>/<i // 50 % 50>/<i>``), and prints the seconds and their ratio. The
QoS discovery tokens put the key first for this reason (middleware/dds/discovery.py).
"""

from __future__ import annotations

import sys
import time

import zenoh


def declare_s(session: zenoh.Session, keys: list[str]) -> float:
    """Seconds to declare a token on each of ``keys`` (they stay declared until the session
    closes)."""
    t0 = time.perf_counter()
    tokens = [session.liveliness().declare_token(k) for k in keys]
    elapsed = time.perf_counter() - t0
    for t in tokens:
        t.undeclare()
    return elapsed


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    n = int(args[0]) if args else 4000
    config = zenoh.Config()
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", "[]")
    with zenoh.open(config) as session:
        flat = declare_s(session, [f"flat/{i}" for i in range(n)])
        deep = declare_s(session, [f"deep/{i % 50}/{i // 50 % 50}/{i}" for i in range(n)])
    print(f"{n} tokens: flat {flat:.3f} s, spread {deep:.3f} s, flat / spread {flat / deep:.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
