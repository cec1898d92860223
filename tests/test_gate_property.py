"""Property: what `zfleet validate` accepts runs; what it refuses gets exit 2 and one line.

Hypothesis mutates the built-in scenarios' fields (any leaf of the resolved scenario, tables
included) to hostile values — NaN, +-inf, huge, tiny, negative, long strings, deep nesting,
the bounds of the field's own type. Many examples go through `validate` only (in process); a
few that it accepts run 50 lock-step ticks through the real processes (`zfleet run`).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import re
import subprocess
import tomllib
import typing
from pathlib import Path
from typing import Any

import msgspec
import pytest
from hypothesis import HealthCheck, Phase, assume, given, settings
from hypothesis import strategies as st

from zfleet.launch import cli
from zfleet.launch import scenario as S
from zfleet.middleware.dds import gate

from .conftest import ZFLEET, assert_no_orphans

NAMES = S.builtin_names()
RESOLVED = {n: tomllib.loads(S.to_toml(S.load(n))) for n in NAMES}
TICKS = 50


def _leaves(obj: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = []
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += [(*prefix, k), *_leaves(v, (*prefix, k))]
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += [(*prefix, i), *_leaves(v, (*prefix, i))]
    return out


PATHS = {n: _leaves(RESOLVED[n]) for n in NAMES}


def _deep(n: int) -> list[Any]:
    d: list[Any] = [1.0]
    for _ in range(n):
        d = [d]
    return d


HOSTILE = st.one_of(
    st.sampled_from(
        [
            math.nan,
            math.inf,
            -math.inf,
            1e308,
            -1e308,
            1e-300,
            -1e-300,
            0.0,
            -1.0,
            -5,
            0,
            2**63 - 1,
            -(2**63),
            True,
            "",
            "../../x",
            "/abs/x",
            "a/b",
            "x\n",
            "a" * 10_000,
            "point",
            "l1",
            [],
            {},
            [math.nan] * 3,
            {"x": math.nan},
            {"a\nb": 0.5},
            {"k" * 100: 1},
        ]
    ),
    st.integers(9, 60).map(_deep),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(2**63), 2**63 - 1),
    st.text(max_size=80),
)


def _bounds(path: tuple[Any, ...]) -> list[Any]:
    """Edge values of the field's own type at ``path`` (valid ones, mostly)."""
    tp = gate._type_at(S.Scenario, tuple(p for p in path))
    out: list[Any] = []
    if typing.get_origin(tp) is typing.Annotated:
        base, *metas = typing.get_args(tp)
        for m in metas:
            if not isinstance(m, msgspec.Meta):
                continue
            for edge, nudge in ((m.ge, 0.0), (m.le, 0.0), (m.gt, 1e-9), (m.lt, -1e-9)):
                if edge is not None:
                    out.append(type(edge)(edge + nudge) if base is float else int(edge))
    base = gate._strip(tp)
    if typing.get_origin(base) is typing.Literal:
        out += list(typing.get_args(base))
    if base is bool:
        out += [True, False]
    return out


def _mutate(raw: dict[str, Any], path: tuple[Any, ...], value: Any) -> None:
    node: Any = raw
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value


def _write(tmp: Path, raw: dict[str, Any]) -> Path | None:
    f = tmp / "gen.toml"
    try:
        f.write_text(msgspec.toml.encode(raw).decode())
    except (TypeError, ValueError, OverflowError, RecursionError):
        return None  # not expressible in TOML (e.g. an empty key)
    return f


def validate(f: Path) -> tuple[int, list[str]]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = cli.main(["validate", str(f)])
    return code, [x for x in err.getvalue().splitlines() if x.strip()]


def _finite(obj: Any, where: str = "") -> None:
    """Every float of an accepted scenario is finite (a fault may last ``inf``: until the
    end)."""
    if isinstance(obj, float):
        assert math.isfinite(obj) or (where.endswith(".duration") and obj == math.inf), where
    elif isinstance(obj, dict):
        for k, v in obj.items():
            _finite(v, f"{where}.{k}")
    elif isinstance(obj, list | tuple):
        for i, v in enumerate(obj):
            _finite(v, f"{where}[{i}]")


LINE = re.compile(r"^zfleet: (?P<src>.+?): field '(?P<field>[^']+)': (?P<problem>.+)$")


def check_refusal(f: Path, lines: list[str]) -> None:
    assert len(lines) == 1, lines
    m = LINE.match(lines[0])
    assert m and m["src"] == str(f), lines[0]
    problem = m["problem"]
    # names the value: msgspec's "got ...", ours "got ...", or the offending value quoted
    assert (
        "got " in problem
        or "unknown field" in problem
        or re.search(r"'[^']*'", problem)
        or re.search(r"\d", problem)
    ), lines[0]


@pytest.mark.unit
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_validate_accepts_runnable_or_refuses_on_one_line(tmp_path_factory, data) -> None:
    name = data.draw(st.sampled_from(NAMES))
    raw = json.loads(json.dumps(RESOLVED[name]))
    n = data.draw(st.integers(1, 3))
    for _ in range(n):
        path = data.draw(st.sampled_from(PATHS[name]))
        edges = _bounds(path)
        value = data.draw(st.sampled_from(edges) if edges and data.draw(st.booleans()) else HOSTILE)
        try:
            _mutate(raw, path, value)
        except (KeyError, IndexError, TypeError):
            continue
    f = _write(tmp_path_factory.mktemp("gen"), raw)
    assume(f is not None)
    code, lines = validate(f)
    if code == 0:
        sc = S.load(str(f))
        _finite(msgspec.to_builtins(sc))
        S.world_spec(sc)
        for v in sc.vehicles:
            S.agent_spec(sc, v.id)
    else:
        assert code == 2, (code, lines)
        check_refusal(f, lines)


# link faults at the edges of their bounds (process faults need the launcher's timing)
FAULTS = st.fixed_dictionaries(
    {
        "kind": st.sampled_from(["drop", "delay", "partition"]),
        "links": st.sampled_from([["*->*"], ["uav1->auv*"], ["world->auv1"], ["auv*->world"]]),
        "agents": st.sampled_from([["auv1"], ["uav1", "auv2"]]),
        "rate": st.sampled_from([0.0, 0.5, 1.0]),
        "delay": st.sampled_from([0.0, 0.03, 60.0]),
        "jitter": st.sampled_from([0.0, 60.0]),
        "start": st.sampled_from([0.0, 0.1, 86_400.0]),
        "duration": st.sampled_from([1e-9, 0.2, 86_400.0, math.inf]),
    }
)


# Fields whose extreme values are about the machine, not the fleet: a 1 s start-up budget is
# valid and a loaded machine may miss it (exit 4, "agents never came up").
TIMING = {("clock", "start_timeout")}


# no shrinking: each example is a real run of several processes (a failure prints its file)
@pytest.mark.system
@settings(
    max_examples=2,
    deadline=None,
    derandomize=True,
    phases=[Phase.generate],
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
@given(data=st.data())
def test_accepted_extremes_run_50_lockstep_ticks(tmp_path_factory, data) -> None:
    name = data.draw(st.sampled_from([n for n in NAMES if n != "swarm"]))
    raw = json.loads(json.dumps(RESOLVED[name]))
    numeric = [p for p in PATHS[name] if _bounds(p) and tuple(p) not in TIMING]
    for path in data.draw(st.lists(st.sampled_from(numeric), min_size=2, max_size=4)):
        _mutate(raw, path, data.draw(st.sampled_from(_bounds(path))))
    raw["faults"] = data.draw(st.lists(FAULTS, max_size=2))
    # quick and bounded: point models, lock-step, 50 ticks of whatever dt was drawn
    raw["models"] = {"uav": "point", "auv": "point"}
    for v in raw["vehicles"]:
        v.pop("model", None)
    raw["clock"]["mode"] = "lockstep"
    raw["duration"] = TICKS * raw["clock"]["dt"]
    tmp = tmp_path_factory.mktemp("run")
    f = _write(tmp, raw)
    assume(f is not None)
    code, lines = validate(f)
    if code != 0:
        check_refusal(f, lines)
    assume(code == 0)
    print(f"generated scenario: {f}")
    out = tmp / "out"
    n = len(raw["vehicles"])
    r = subprocess.run(
        [*ZFLEET, "run", str(f), "--out", str(out), "--no-report", "--agents-per-process", str(n)],
        capture_output=True,
        text=True,
        timeout=240,
    )
    tail = (r.stdout + r.stderr)[-3000:]
    assert r.returncode == 0 and "Traceback" not in r.stderr, tail
    m = json.loads((out / "metrics.json").read_text())
    assert m["complete"] is True and m["ticks"] == TICKS, m
    main = "formation_rms_m" if raw["task"] == "formation" else "containment_error_max_m"
    for key in (main, "min_separation_m", "z_rms_m"):
        assert isinstance(m[key], float) and math.isfinite(m[key]), (key, m[key])
    for key, value in m.items():  # JSON has null for a non-finite number: none slipped in
        assert not isinstance(value, float) or math.isfinite(value), (key, value)
    # what validates fits the wire: no message of the run failed to decode
    assert m["decode_errors"] == 0 and m["rejected"] == 0, m
    assert_no_orphans(out)
