"""Issue 18's files that validated but hung or crashed `run`, or ran with silently wrong
results: each is now refused by `zfleet validate` with exit 2 and one line naming the file,
the field and the value."""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import msgspec
import pytest

from zfleet.launch import cli
from zfleet.launch import scenario as S
from zfleet.middleware.fleet.messages import MAX_OBSTACLES, Obstacles

pytestmark = pytest.mark.unit

BASE, _ = S.load_raw("containment")
LONG = "a" * 10_000
NAN, INF = math.nan, math.inf


def _fault(**kw: Any) -> list[dict[str, Any]]:
    return [{"kind": "delay", "links": ["auv1->auv2"], **kw}]


# (what, path, value, field named in the message, value shown in the message)
CASES: list[tuple[str, tuple[Any, ...], Any, str, str]] = [
    ("fault delay NaN", ("faults",), _fault(delay=NAN), "faults[0].delay", "nan"),
    ("fault delay inf", ("faults",), _fault(delay=INF), "faults[0].delay", "inf"),
    ("fault jitter NaN", ("faults",), _fault(delay=0.1, jitter=NAN), "faults[0].jitter", "nan"),
    ("fault start NaN", ("faults",), _fault(start=NAN), "faults[0].start", "nan"),
    (
        "freeze 1e308 s",
        ("faults",),
        [{"kind": "freeze", "agents": ["auv1"], "duration": 1e308}],
        "faults[0].duration",
        "1e+308",
    ),
    ("start_timeout inf", ("clock", "start_timeout"), INF, "clock.start_timeout", "inf"),
    ("duration 1e308", ("duration",), 1e308, "duration", "1e+308"),
    ("dt 1e-300", ("clock", "dt"), 1e-300, "clock.dt", "1e-300"),
    ("step_timeout 1e308", ("clock", "step_timeout"), 1e308, "clock.step_timeout", "1e+308"),
    ("neighbour_timeout 1e308", ("neighbour_timeout",), 1e308, "neighbour_timeout", "1e+308"),
    ("backoff 1e308", ("supervision", "backoff"), 1e308, "supervision.backoff", "1e+308"),
    ("10k-char vehicle id", ("vehicles", 0, "id"), LONG, "vehicles[0].id", "10000 characters"),
    ("10k-char fleet", ("fleet",), LONG, "fleet", "10000 characters"),
    (
        "10k-char leader",
        ("vehicles", 4, "weights"),
        {LONG: 1.0},
        "vehicles[4] (auv1).weights",
        "10000 characters",
    ),
    (
        "1,025 obstacles",
        ("obstacles",),
        [{"center": [50.0, 50.0, 0.0], "radius": 1.0}] * 1025,
        "obstacles",
        "1025 items",
    ),
    (
        "NaN weight",
        ("vehicles", 4, "weights", "uav1"),
        NAN,
        "vehicles[4] (auv1).weights.uav1",
        "nan",
    ),
    ("NaN flocking gain", ("flocking", "k"), NAN, "flocking.k", "nan"),
    ("NaN controller gain", ("controller", "kp"), NAN, "controller.kp", "nan"),
    ("NaN altitude", ("uav_altitude",), NAN, "uav_altitude", "nan"),
    ("NaN depth", ("auv_depth",), NAN, "auv_depth", "nan"),
    ("NaN waypoint", ("path", "waypoints", 1, 0), NAN, "path.waypoints[1][0]", "nan"),
    ("NaN start", ("vehicles", 0, "start", 2), NAN, "vehicles[0] (uav1).start[2]", "nan"),
    ("inf speed", ("path", "speed"), INF, "path.speed", "inf"),
    ("negative neighbour_timeout", ("neighbour_timeout",), -1.0, "neighbour_timeout", "-1.0"),
    (
        "density_scale -1",
        ("environment", "density_scale"),
        -1.0,
        "environment.density_scale",
        "-1.0",
    ),
    ("max_restarts -5", ("supervision", "max_restarts"), -5, "supervision.max_restarts", "-5"),
    ("NaN tau", ("vehicles", 1, "tau"), NAN, "vehicles[1] (uav2).tau", "nan"),
    ("inf current", ("environment", "current"), [INF, 0.0, 0.0], "environment.current[0]", "inf"),
    ("huge wind", ("environment", "wind"), [0.0, 1e300, 0.0], "environment.wind[1]", "1e+300"),
    (
        "NaN obstacle radius",
        ("obstacles",),
        [{"center": [1.0, 1.0, 0.0], "radius": NAN}],
        "obstacles[0].radius",
        "nan",
    ),
    ("seed -1", ("seed",), -1, "seed", "-1"),
    (
        "a weight keyed by a newline",
        ("vehicles", 4, "weights"),
        {"a\nb": 1.0},
        "vehicles[4] (auv1).weights",
        "'a\\nb'",
    ),
    (
        "a NaN weight keyed by a newline",
        ("vehicles", 4, "weights"),
        {"uav1": 0.5, "x\ny": NAN},
        "vehicles[4] (auv1).weights['x\\ny']",
        "nan",
    ),
    ("graph.k 0", ("graph", "k"), 0, "graph.k", "0"),
    ("metrics axis 7", ("metrics", "axes"), [0, 7], "metrics.axes[1]", "7"),
    ("absolute name", ("name",), "/tmp/escape", "name", "'/tmp/escape'"),
    ("../ name", ("name",), "../../escape", "name", "'../../escape'"),
    ("name with /", ("name",), "a/b", "name", "'a/b'"),
    ("name ..", ("name",), "a..b", "name", "'a..b'"),
    ("name with a newline", ("name",), "run\n", "name", "'run\\n'"),
    (
        "deep value",
        ("path", "waypoints"),
        "DEEP",
        "path.waypoints[0][0][0][0][0][0]",
        "a list of 1 items",
    ),
    ("a day of ticks at 10 kHz", ("clock",), {"dt": 1e-4, "physics_dt": 1e-4}, "duration", "ticks"),
]


def _deep(n: int) -> list[Any]:
    d: list[Any] = [0.0]
    for _ in range(n):
        d = [d]
    return d


def _set(raw: dict[str, Any], path: tuple[Any, ...], value: Any) -> None:
    node: Any = raw
    for p in path[:-1]:
        node = node.setdefault(p, {}) if isinstance(node, dict) else node[p]
    node[path[-1]] = value


def validate(f: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, list[str]]:
    """`zfleet validate FILE` in this process: (exit code, non-empty stderr lines)."""
    code = cli.main(["validate", str(f)])
    err = capsys.readouterr().err
    return code, [x for x in err.splitlines() if x.strip()]


@pytest.mark.parametrize("what,path,value,field,shown", CASES, ids=[c[0] for c in CASES])
def test_hostile_value_is_refused_on_one_line(
    tmp_path, capsys, what, path, value, field, shown
) -> None:
    raw = copy.deepcopy(BASE)
    if what == "a day of ticks at 10 kHz":
        raw["duration"] = 86_400.0
        raw["clock"].update(value)
    else:
        _set(raw, path, _deep(40) if value == "DEEP" else value)
    f = tmp_path / "hostile.toml"
    f.write_text(msgspec.toml.encode(raw).decode())
    code, lines = validate(f, capsys)
    assert code == 2 and len(lines) == 1, lines
    line = lines[0]
    assert line.startswith(f"zfleet: {f}: field {field!r}"), line
    assert shown in line, line


def test_nested_toml_5000_deep_is_one_line(tmp_path, capsys) -> None:
    f = tmp_path / "deep.toml"
    f.write_text("x = " + "[" * 5000 + "]" * 5000 + "\n")
    code, lines = validate(f, capsys)
    assert code == 2 and len(lines) == 1 and str(f) in lines[0] and "deep" in lines[0], lines
    g = tmp_path / "deep2.toml"
    g.write_text('extends = "formation"\nx = ' + "{a = " * 5000 + "1" + "}" * 5000 + "\n")
    code, lines = validate(g, capsys)
    assert code == 2 and len(lines) == 1 and str(g) in lines[0], lines


def test_what_validates_fits_the_wire() -> None:
    """The scenario's obstacle cap is the Obstacles message's: 1,024 validate and decode."""
    raw = copy.deepcopy(BASE)
    raw["obstacles"] = [
        {"center": [50.0 + i, 50.0, 0.0], "radius": 0.5} for i in range(MAX_OBSTACLES)
    ]
    sc = S.decode(raw, "x.toml")
    wire = msgspec.msgpack.encode(Obstacles(obstacles=S.world_spec(sc).obstacles))
    assert len(msgspec.msgpack.decode(wire, type=Obstacles).obstacles) == MAX_OBSTACLES


def test_run_folder_name_stays_under_runs(tmp_path) -> None:
    from zfleet.launch.launcher import default_out_dir

    for name in ("formation", "my.run-2", "x_y"):
        out = default_out_dir(S.load("formation", [f"name={name!r}"]), tmp_path / "runs")
        assert out.resolve().parent == (tmp_path / "runs").resolve()
