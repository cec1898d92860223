"""``python -m bench``'s report (bench/report.py, bench/__main__.py) from synthetic results.

Unit: no benchmark runs and no process starts. Every issue-23.6 target appears with a verdict;
a part that did not run (or failed) leaves its targets N/A with the reason; the verdicts flip
from PASS to MISS at the limits; the generated document's sections are numbered once,
1, 2, ..., each with its command; a failing part does not stop the others.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from bench import __main__ as bench_main
from bench import report as rep
from bench.codec import CodecResult
from bench.pubsub import Result
from bench.scale import ScaleResult
from bench.scenarios import ScenarioResult

pytestmark = pytest.mark.unit

# issue 23.6's rows, by key: the part whose result decides each
ISSUE_23_6 = {
    "23.6 skeleton": rep.SKELETON,
    "23.6 host rtf router": rep.SKELETON,
    "23.6 host rtf p2p": rep.SKELETON,
    "23.6 host skeleton router": rep.SKELETON,
    "23.6 host skeleton p2p": rep.SKELETON,
    "23.6 realtime late": rep.SCALE,
    "23.6 realtime overrun": rep.SCALE,
    "23.6 startup": rep.STARTUP,
    "23.6 dds p2p": rep.PUBSUB,
    "23.6 dds router": rep.PUBSUB,
    "23.6 l1 step quadrotor": rep.AGENT_TICK,
    "23.6 l1 step mares": rep.AGENT_TICK,
    "23.6 l1 rtf": rep.L1_RTF,
}


def full(
    zfleet: float = 2.0,
    skeleton: float = 2.0,
    host: float = 9.0,
    host_skel: float = 10.0,
    late: int = 0,
    overruns: int = 0,
    startup_s: float = 9.0,
    typed: float = 90_000.0,
    dds: float = 20_000.0,
    l1_us: float = 40.0,
    l1_rtf: float = 1.0,
) -> rep.Results:
    """Results of a run in which every part measured something."""
    r = rep.Results(commands={"all": "python -m bench"}, msgs=20_000)
    r.pubsub = [
        Result("zfleet@router", p50_us=190.0, throughput={1: typed}),
        Result("raw@router", p50_us=160.0, throughput={1: 240_000.0}),
        Result("decode@router", p50_us=170.0, throughput={1: 130_000.0}),
        Result("zfleet@p2p", p50_us=120.0, throughput={1: typed}),
        Result("raw@p2p", p50_us=100.0, throughput={1: 350_000.0}),
        Result("decode@p2p", p50_us=105.0, throughput={1: 150_000.0}),
        Result("dds", p50_us=190.0, throughput={1: dds / 2}),
        Result("dds-octets", p50_us=180.0, throughput={1: dds}),
    ]
    r.codecs = [CodecResult("msgspec.msgpack (wire)", 0.7, 2.1, 288)]
    r.scenarios = [ScenarioResult("containment", 9, 500, 2.0, 250.0, 2.5, 0, 6.0)]
    r.skeleton = {
        "zfleet": [zfleet] * 3,
        "zfleet-p2p": [zfleet * 0.8] * 3,
        "skeleton": [skeleton] * 3,
        "skeleton-zero": [6.0] * 3,
        "zfleet-host": [host] * 3,
        "zfleet-host-p2p": [host] * 3,
        "skeleton-host": [host_skel] * 3,
        "skeleton-host-p2p": [host_skel] * 3,
    }
    r.threads = {
        "zfleet": {
            "world": {"python": 1.8, "rx-N": 1.0},
            rep.prof_mod.ROUTER: {"tx-N": 0.9, "rx-N": 0.8},
            "auv2": {"rx-N": 1.0, "python": 0.4},
            "uav1": {"rx-N": 0.9, "python": 0.5},
        },
        "skeleton": {
            "world": {"python": 0.5, "rx-N": 0.6, "tx-N": 0.6},
            "auv2": {"python": 0.5, "rx-N": 0.2},
            "uav1": {"python": 0.4, "rx-N": 0.1},
        },
        "zfleet-host": {
            "world": {"python": 1.0},
            rep.prof_mod.ROUTER: {"tx-N": 0.1},
            rep.prof_mod.HOST: {"rx-N": 1.9},
        },
        "skeleton-host": {"world": {"python": 0.7}, rep.prof_mod.HOST: {"python": 1.0}},
    }
    r.scale = [
        ScaleResult(100, 13, "lockstep", 8, 200, 1.2, 370.0, 600.0, late=0, overruns=0),
        ScaleResult(100, 13, "realtime", 8, 200, 1.0, 380.0, 600.0, late=late, overruns=overruns),
    ]
    r.startup = ScaleResult(500, 63, "lockstep", 8, 50, 0.1, startup_s=startup_s, wall_s=30.0)
    r.agent_tick = {
        "Cascade.command PD+quadrotor": [9.0],
        "Cascade.command PD+mares": [18.0],
        "Cascade.command L1+quadrotor": [l1_us],
        "Cascade.command L1+mares": [l1_us],
        "containment uav1 (leader, quadrotor)": [40.0, 50.0],
    }
    r.l1_rtf = {"baseline": [2.0, 2.0, 2.0], "l1": [2.0 * l1_rtf] * 3}
    r.l1_cpu = {"baseline": [15.5, 16.0, 15.8], "l1": [25.6, 26.0, 27.3]}
    r.physics = ["## Physics", "", "| a | b |", "|---|---:|", "| x | 1 |", ""]
    return r


def by_key(r: rep.Results) -> dict[str, rep.Target]:
    return {t.key: t for t in rep.targets(r)}


def test_every_issue_23_6_target_has_a_verdict() -> None:
    tg = by_key(full())
    assert {k for k in tg if k.startswith("23.6")} == set(ISSUE_23_6)
    for key in ISSUE_23_6:
        assert tg[key].verdict in ("PASS", "MISS"), (key, tg[key])
    # these synthetic numbers meet every target
    assert all(tg[k].verdict == "PASS" for k in ISSUE_23_6), {
        k: tg[k].line() for k in ISSUE_23_6 if tg[k].verdict != "PASS"
    }


@pytest.mark.parametrize("part", sorted(set(ISSUE_23_6.values())))
def test_a_part_that_did_not_run_leaves_its_targets_na_with_the_reason(part: str) -> None:
    r = full()
    setattr(r, part, None)
    r.failed[part] = f"failed: RuntimeError: {part} broke"
    tg = by_key(r)
    for key, owner in ISSUE_23_6.items():
        if owner == part:
            assert tg[key].verdict == "N/A", key
            assert f"{part} broke" in tg[key].detail, (key, tg[key].detail)
        else:
            assert tg[key].verdict == "PASS", key
    doc = rep.document(r, {}, "python -m bench", 1.0)
    assert f"{part} broke" in doc  # the section says so too, not only the targets table


def test_nothing_run_every_target_na_and_every_section_still_there() -> None:
    r = rep.Results()
    for p in rep.PARTS:
        r.failed[p] = f"skipped (--no-{p})"
    tg = rep.targets(r)
    assert {t.verdict for t in tg} == {"N/A"}
    assert all(t.detail.startswith("skipped") for t in tg), [t.detail for t in tg]
    doc = rep.document(r, {}, "python -m bench", 1.0)
    titles = re.findall(r"^## \d+\. (.+)$", doc, re.M)
    assert len(titles) == len(rep.sections(full())) and "Method" in titles


def test_one_failed_case_of_a_part_is_named() -> None:
    r = full()
    assert r.skeleton is not None
    r.skeleton["zfleet-host-p2p"] = []
    r.skeleton_errors["zfleet-host-p2p"] = "exit 3: world lost its agents"
    tg = by_key(r)
    assert tg["23.6 host rtf p2p"].verdict == "N/A"
    assert "world lost its agents" in tg["23.6 host rtf p2p"].detail
    assert tg["23.6 host skeleton p2p"].verdict == "N/A"
    assert tg["23.6 host rtf router"].verdict == "PASS"


def test_dds_unavailable_is_na_with_why() -> None:
    r = full()
    assert r.pubsub is not None
    r.pubsub = [p for p in r.pubsub if p.label not in ("dds", "dds-octets")]
    r.pubsub += [
        Result("dds", error="cyclonedds not importable: x"),
        Result("dds-octets", error="y"),
    ]
    tg = by_key(r)
    assert tg["23.6 dds p2p"].verdict == "N/A"
    assert "cyclonedds not importable" in tg["23.6 dds p2p"].detail
    assert tg["9 throughput p2p"].verdict in ("PASS", "MISS")


def test_the_best_dds_case_is_the_comparison() -> None:
    r = full(typed=60_000.0, dds=20_000.0)  # dds-octets 20k, dds (IDL) 10k
    t = by_key(r)["23.6 dds p2p"]
    assert t.value == pytest.approx(3.0) and "dds-octets" in t.detail
    assert "20,000 messages each" in t.detail


# the limits, exactly at them (PASS) and just past them (MISS)
FLIPS = [
    ("23.6 skeleton", {"zfleet": 0.9, "skeleton": 1.0}, {"zfleet": 0.89, "skeleton": 1.0}),
    ("23.6 host rtf router", {"host": 8.0}, {"host": 7.99}),
    (
        "23.6 host skeleton router",
        {"host": 7.0, "host_skel": 10.0},
        {"host": 6.99, "host_skel": 10.0},
    ),
    ("23.6 realtime late", {"late": 0}, {"late": 1}),
    ("23.6 realtime overrun", {"overruns": 0}, {"overruns": 1}),
    ("23.6 startup", {"startup_s": 10.0}, {"startup_s": 10.01}),
    ("23.6 dds p2p", {"typed": 60_000.0}, {"typed": 59_999.0}),
    ("23.6 l1 step mares", {"l1_us": 60.0}, {"l1_us": 60.01}),
    ("23.6 l1 rtf", {"l1_rtf": 0.85}, {"l1_rtf": 0.849}),
]


@pytest.mark.parametrize(("key", "at", "past"), FLIPS, ids=[f[0] for f in FLIPS])
def test_verdict_flips_at_the_limit(key: str, at: dict[str, float], past: dict[str, float]) -> None:
    assert by_key(full(**at))[key].verdict == "PASS"  # type: ignore[arg-type]
    assert by_key(full(**past))[key].verdict == "MISS"  # type: ignore[arg-type]


@given(
    limit=st.floats(0.01, 1e4),
    rel=st.floats(-0.5, 0.5).filter(lambda x: abs(x) > 1e-9),
    higher=st.booleans(),
)
def test_target_verdict_is_the_side_of_the_limit(limit: float, rel: float, higher: bool) -> None:
    value = limit * (1 + rel)
    t = rep.Target("k", "n", value, limit, higher, "")
    assert t.verdict == ("PASS" if (value >= limit) == higher or value == limit else "MISS")
    assert rep.Target("k", "n", limit, limit, higher, "").verdict == "PASS"
    assert rep.Target("k", "n", None, limit, higher, "why").verdict == "N/A"


def test_sections_are_numbered_once_with_their_commands() -> None:
    r = full()
    r.commands |= {rep.SKELETON: "python -m bench.skeleton --hosts --duration 4 --repeat 3"}
    doc = rep.document(r, {"nproc": "2"}, "python -m bench", 600.0)
    heads = re.findall(r"^(#+) (.*)$", doc, re.M)
    numbered = [h for lvl, h in heads if lvl == "##"]
    nums = [int(h.split(".", 1)[0]) for h in numbered]
    assert nums == list(range(1, len(nums) + 1)), numbered
    titles = [h.split(". ", 1)[1] for h in numbered]
    assert len(set(titles)) == len(titles)
    assert titles[0] == "Targets" and titles[-1] == "Method"
    assert "python -m bench.skeleton --hosts --duration 4 --repeat 3" in doc
    # every section but the prose has a command line under its heading
    blocks = re.split(r"^## \d+\. .*$", doc, flags=re.M)[1:]
    for title, block in zip(titles, blocks, strict=True):
        if title != "Method":
            assert block.lstrip().startswith("Command: `"), title


def test_the_targets_table_holds_every_target_with_its_verdict() -> None:
    r = full(late=3, startup_s=12.0)
    doc = rep.document(r, {}, "python -m bench", 1.0)
    table = doc.split("## 2.")[0]
    for t in rep.targets(r):
        assert re.search(rf"^\| {t.verdict} \| {re.escape(t.name)} \|", table, re.M), t.name
    assert "| MISS | 100 agents at 50 Hz realtime, batched hosts: late commands |" in table


def test_where_the_cpu_goes_compares_zfleet_and_skeleton_per_process() -> None:
    doc = rep.document(full(), {}, "python -m bench", 1.0)
    sec = doc.split("Where the CPU goes")[1].split("\n## ")[0]
    # auv2: zfleet 1.40 against the skeleton's 0.70 ms per tick
    assert re.search(r"\| auv2 \| 1\.40 \| 0\.70 \| 0\.70 \|", sec), sec
    assert "(in the world's)" in sec  # the skeleton's router is not a process of its own
    # per process, largest excess first: world 2.80 - 1.70, uav1 1.40 - 0.50, auv2 1.40 - 0.70
    assert "world +1.10 ms (1.6x), uav1 +0.90 ms (2.8x), auv2 +0.70 ms (2.0x)" in sec, sec
    # 2.8 + 1.7 + 4 x 1.4 + 5 x 1.4 against 1.7 + 4 x 0.5 + 5 x 0.7
    assert "zfleet 17.1 ms, skeleton 7.2 ms of CPU per tick (2.38x)" in sec, sec


def _args(**kw: object) -> argparse.Namespace:
    a = bench_main.parser().parse_args([])
    for k, v in kw.items():
        setattr(a, k, v)
    return a


def test_a_failing_part_is_recorded_and_the_rest_run() -> None:
    ran: list[str] = []

    def ok(name: str):  # noqa: ANN202
        def fn(r: rep.Results, a: argparse.Namespace) -> None:
            ran.append(name)
            if name == rep.L1_RTF:
                r.l1_rtf = {"baseline": [1.0], "l1": [1.0]}

        return fn

    def boom(r: rep.Results, a: argparse.Namespace) -> None:
        raise RuntimeError("the skeleton's world never saw its agents")

    parts = {p: ("", ok(p)) for p in (rep.CODEC, rep.L1_RTF)}
    parts[rep.SKELETON] = ("", boom)
    r = rep.Results()
    bench_main.run_parts(r, _args(), [rep.CODEC, rep.SKELETON, rep.L1_RTF], parts)
    assert ran == [rep.CODEC, rep.L1_RTF]
    assert "never saw its agents" in r.failed[rep.SKELETON]
    assert set(r.seconds) == {rep.CODEC, rep.SKELETON, rep.L1_RTF}
    tg = by_key(r)
    assert tg["23.6 skeleton"].verdict == "N/A" and "never saw" in tg["23.6 skeleton"].detail
    assert tg["23.6 l1 rtf"].verdict == "PASS"


def test_flags_choose_the_parts_and_say_why_the_others_did_not_run() -> None:
    r = rep.Results()
    chosen = bench_main.chosen_parts(_args(no_scale=True), r)
    assert rep.SCALE not in chosen and rep.PYSPY not in chosen
    assert r.failed[rep.SCALE] == "skipped (--no-scale)"
    assert chosen == [p for p in rep.PARTS if p != rep.SCALE]
    r = rep.Results()
    assert bench_main.chosen_parts(_args(only="codec,pyspy"), r) == [rep.CODEC, rep.PYSPY]
    assert r.failed[rep.SKELETON] == "not run (--only codec,pyspy)"
    with pytest.raises(SystemExit, match="no such part"):
        bench_main.chosen_parts(_args(only="nope"), rep.Results())


def test_saved_results_render_the_same_document(tmp_path: Path) -> None:
    r = full(late=2)
    r.failed[rep.STARTUP] = "skipped (--no-startup)"
    r.startup = None
    path = tmp_path / "results.json"
    bench_main.save(path, r, {"nproc": "2"}, "python -m bench", 600.0)
    back, info, command, elapsed = bench_main.load(path)
    assert back == r and info == {"nproc": "2"} and elapsed == 600.0
    out = tmp_path / "BENCHMARKS.md"
    assert bench_main.main(["--render", str(path), "--out", str(out)]) == 0
    stamp = re.compile(r"^- Date: .*$", re.M)
    want = rep.document(r, info, command, elapsed)
    assert stamp.sub("", out.read_text()) == stamp.sub("", want)


def test_a_file_that_is_not_results_is_refused_by_name(tmp_path: Path) -> None:
    path = tmp_path / "x.json"
    path.write_text('{"results": {"scale": "many"}}')
    with pytest.raises(SystemExit, match=r"--render .*x\.json: not a results file"):
        bench_main.load(path)


def test_the_l1_section_shows_each_run_and_its_cpu() -> None:
    doc = rep.document(full(l1_rtf=0.9), {}, "python -m bench", 1.0)
    sec = doc.split("L1 against the baseline law")[1].split("\n## ")[0]
    assert "| baseline | 2.00, 2.00, 2.00 | 2.00x | 15.5, 16.0, 15.8 |" in sec, sec
    assert "| l1 | 1.80, 1.80, 1.80 | 1.80x | 25.6, 26.0, 27.3 |" in sec, sec
    assert "L1 / baseline: **0.90x**" in sec


def test_every_part_of_the_report_has_a_runner_and_a_flag() -> None:
    assert list(bench_main.PARTS) == [*rep.PARTS, rep.PYSPY]
    a = bench_main.parser().parse_args([])
    for p in rep.PARTS:
        assert getattr(a, f"no_{p}") is False


def test_the_terminal_report_ends_with_every_target_line() -> None:
    r = full(l1_us=75.0)
    text = "\n".join(rep.render(rep.sections(r, md=False), md=False))
    tail = text.split("Targets")[-1]
    for t in rep.targets(r):
        assert t.line() in tail
    assert re.search(r"^MISS  L1 step: Cascade.command with L1 \+ mares", tail, re.M)


def test_a_failed_cpu_run_leaves_no_total_of_its_layout() -> None:
    r = full()
    assert r.threads is not None
    del r.threads["zfleet"]
    r.thread_errors["zfleet"] = "the run ended before two progress lines"
    doc = rep.document(r, {}, "python -m bench", 1.0)
    sec = doc.split("Where the CPU goes")[1].split("**one batched host**")[0]
    assert "errors: zfleet: the run ended before two progress lines" in sec
    assert "| all measured | - | 2.90 | - |" in sec, sec  # no total against a missing run
    assert "| world | error | 1.70 | - |" in sec
