"""Run every conformance case on CycloneDDS and on zfleet and write the table into docs/QOS.md.

``python -m tests.conformance.table`` (``--cases A B ...`` for some; ``--no-write`` to only
print). The table goes between the ``conformance:begin`` / ``conformance:end`` markers of
docs/QOS.md; every row whose verdicts differ carries its explanation from :data:`WHY`.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from .cases import CASES, NOT_APPLICABLE, SLOW_N
from .driver import DRIVERS, dds_unavailable
from .runner import run_case

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "QOS.md"
BEGIN, END = "<!-- conformance:begin -->", "<!-- conformance:end -->"

# Why zfleet and CycloneDDS differ, per case (shown where the verdicts differ, or where the
# details differ in a way worth saying).
WHY: dict[str, str] = {
    "SlowReader": "both account for every sample the same way: a writer whose history is "
                  "full waits `max_blocking_time` (0.1 s) and then *refuses* the write "
                  "(DDS RETCODE_TIMEOUT; zfleet `put()` False, `blocking_timeout`), counted "
                  "by the writer; a zfleet reader counts the refused samples too (their "
                  "sequence numbers are gaps), a DDS reader never hears of them. How many "
                  "are refused depends on the reader's speed and the load",
    "FrozenReader": "as SlowReader: writes are refused after `max_blocking_time` while the "
                    "reader is stopped, everything accepted is delivered once it thaws",
    "TokenFlap": "CycloneDDS has no broker to restart (peers discover each other directly); "
                 "zfleet's clients reconnect after a few seconds and the reader counts what "
                 "the writer sent meanwhile (sequence numbers and heartbeats), and so does "
                 "the writer (the reader's loss reports)",
    "History_0": "where it fails, a failure under load, not a difference: a polling reader "
                 "(every 80 ms, depth 5, a 50 Hz writer) keeps up only while no poll is late "
                 "by more than 20 ms; an earlier generation on the loaded machine polled 22 "
                 "times instead of 23-26 and lost 4; rerun alone it lost none (3 of 3, "
                 "`pytest tests/conformance -k 'zfleet and History_0'`)",
    "Ownership_Runtime": "same behaviour; DDS has no ownership-changed status, zfleet raises "
                         "`ownership_changed` per change",
    "Liveliness_1": "same verdict; zfleet's AUTOMATIC liveliness is the writer's Zenoh token, "
                    "deleted by the router as soon as the killed process's link closes; DDS "
                    "waits for the 1 s lease",
    "Durability_17": "a race in Zenoh's advanced subscriber (zenoh-ext), not in zfleet's "
                     "policies: a TRANSIENT_LOCAL reader asks for history twice, once for all "
                     "writers and once per writer it detects (`detect_late_publishers`); "
                     "live samples are held only while the first query is pending, so a live "
                     "sample arriving between the end of the first and the end of the "
                     "per-writer query is delivered at once and the history replies, being "
                     "older, are dropped. DDS holds a late joiner's live samples until its "
                     "history has arrived. Measured, writer at 50 Hz, reader joining after "
                     ">= 1 s: zfleet writer and reader 1 of 8 late joiners missed the history; "
                     "a raw zenoh-ext reader of the zfleet writer 1 of 10, and 0 of 11 without "
                     "`detect_late_publishers` (kept: it is what replays a writer that "
                     "appears or reconnects after the reader). A writer that has stopped "
                     "writing (Durability_KeepAll_LateJoiner) is not affected",
}


def run(names: list[str]) -> dict[str, dict[str, str]]:
    """Run the cases on both implementations: case -> {backend: cell, backend_v: verdict}."""
    why_not = dds_unavailable()
    rows: dict[str, dict[str, str]] = {n: {} for n in names}
    for backend in ("dds", "zfleet"):
        if backend == "dds" and why_not:
            for n in names:
                rows[n][backend] = f"skipped: {why_not}"
            continue
        drv = DRIVERS[backend]()
        try:
            for n in names:
                out, secs = run_case(drv, n)
                mark = "" if out.ok else "FAIL: "
                rows[n][backend] = f"{mark}{out.verdict} ({out.detail})"
                rows[n][backend + "_v"] = out.verdict
                print(f"{drv.name:10} {n:32} {secs:5.1f} s  {mark}{out.verdict}: {out.detail}",
                      flush=True)
        finally:
            drv.close()
    return rows


def tabulate(rows: dict[str, dict[str, str]]) -> list[tuple[str, str, str, str]]:
    table = []
    for n, r in rows.items():
        note = WHY.get(n, "") if r.get("dds_v") != r.get("zfleet_v") or n in WHY else ""
        table.append((n, r["dds"], r["zfleet"], note))
    return table


def markdown(table: list[tuple[str, str, str, str]], seconds: float) -> str:
    lines = [
        f"Generated by `python -m tests.conformance.table` ({time.strftime('%Y-%m-%d')}, "
        f"{seconds:.0f} s, SlowReader with {SLOW_N:,} samples). Case names: the OMG DDS-RTPS "
        "interoperability suite's (`Test_` dropped); `tests/conformance/cases.py` says what "
        "each checks.",
        "",
        "| case | CycloneDDS | zfleet | why they differ |",
        "|---|---|---|---|",
    ]
    for name, dds, zf, note in table:
        lines.append(f"| {name} | {dds} | {zf} | {note} |")
    lines += ["", "Not applicable (the suite's cases that need what zfleet does not offer):", ""]
    lines += [f"- {k}: {v}" for k, v in NOT_APPLICABLE.items()]
    return "\n".join(lines)


def write(md: str) -> None:
    text = DOC.read_text()
    if BEGIN in text and END in text:
        head, rest = text.split(BEGIN, 1)
        _, tail = rest.split(END, 1)
        text = f"{head}{BEGIN}\n{md}\n{END}{tail}"
    else:
        text = f"{text.rstrip()}\n\n## Conformance against CycloneDDS\n\n{BEGIN}\n{md}\n{END}\n"
    DOC.write_text(text)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--cases", nargs="*", default=list(CASES), choices=list(CASES))
    ap.add_argument("--no-write", action="store_true", help="print only, leave docs/QOS.md")
    ap.add_argument("--save", type=Path, metavar="JSON", help="also keep the results here")
    ap.add_argument("--load", type=Path, metavar="JSON",
                    help="tabulate saved results instead of running (after editing WHY)")
    args = ap.parse_args(argv)
    t0 = time.monotonic()
    if args.load:
        saved = json.loads(args.load.read_text())
        rows, seconds = saved["rows"], saved["seconds"]
    else:
        rows = run(args.cases)
        seconds = time.monotonic() - t0
    if args.save:
        args.save.write_text(json.dumps({"rows": rows, "seconds": seconds}, indent=1))
    md = markdown(tabulate(rows), seconds)
    print(md)
    if not args.no_write:
        write(md)
        print(f"wrote {DOC}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
