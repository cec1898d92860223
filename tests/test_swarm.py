"""Large fleets (issue 9): the generated swarm, the limited neighbour graph, K agents a process."""

import json
import subprocess
import time

import numpy as np
import pytest

from zfleet.launch import scenario as S

from .conftest import ZFLEET, assert_no_orphans, run_zfleet


# ---- swarm expansion + validation --------------------------------------------------------------
@pytest.mark.unit
def test_swarm_expands_into_a_valid_containment_fleet():
    sc = S.load("swarm", ["swarm.followers=12"])
    assert sc.task == "containment" and len(sc.vehicles) == 16
    assert [v.id for v in sc.vehicles[:4]] == ["uav1", "uav2", "uav3", "uav4"]
    assert {S.model_of(sc, v) for v in sc.vehicles} == {"point"}
    leaders = np.array([v.start for v in sc.vehicles if v.role == "leader"])
    order = ["uav1", "uav2", "uav3", "uav4"]
    for v in sc.vehicles[4:]:
        assert v.role == "follower" and v.weights is not None
        w = np.array([v.weights[n] for n in order])
        assert np.all(w >= 0) and abs(w.sum() - 1) < 1e-9
        # the convex combination of the leaders is the follower's grid (start) point
        assert np.allclose((w @ leaders)[:2], v.start[:2])
    half = abs(leaders[0, 0])
    assert all(abs(v.start[0]) < half and abs(v.start[1]) < half for v in sc.vehicles[4:])


@pytest.mark.unit
def test_swarm_square_scales_with_n_and_sets_reach_generated_vehicles():
    small, big = S.load("swarm", ["swarm.followers=4"]), S.load("swarm", ["swarm.followers=400"])
    assert abs(big.vehicles[0].start[0]) > abs(small.vehicles[0].start[0])
    sc = S.load("swarm", ["swarm.followers=30", "vehicles.auv17.tau=0.25"])
    assert next(v for v in sc.vehicles if v.id == "auv17").tau == 0.25
    # the resolved TOML (a run folder's scenario.toml) holds the vehicles, not [swarm]
    text = S.to_toml(sc)
    assert "[swarm]" not in text and text.count("[[vehicles]]") == 34


@pytest.mark.unit
def test_swarm_round_trips(tmp_path):
    sc = S.load("swarm", ["swarm.followers=9"])
    f = tmp_path / "s.toml"
    f.write_text(S.to_toml(sc))
    assert S.load(str(f)) == sc


@pytest.mark.unit
@pytest.mark.parametrize(
    ("assignment", "field"),
    [
        ("swarm.followers=0", "swarm.followers"),
        ('swarm.followers="many"', "swarm.followers"),
        ("swarm.spacing=-1.0", "swarm.spacing"),
        ("swarm.colour=3", "swarm"),
        ("graph.k=0", "graph.k"),
        ('graph.follower_neighbours="star"', "graph.follower_neighbours"),
    ],
)
def test_swarm_errors_name_the_field(assignment, field):
    with pytest.raises(S.ScenarioError) as e:
        S.load("swarm", [assignment])
    assert f"field '{field}" in str(e.value), str(e.value)


@pytest.mark.unit
def test_generated_vehicles_are_validated_by_name():
    with pytest.raises(S.ScenarioError) as e:
        S.load("swarm", ["swarm.followers=5", "vehicles.auv3.tau=9.0"])
    assert "vehicles[6] (auv3).tau" in str(e.value)


@pytest.mark.unit
def test_swarm_with_explicit_vehicles_is_rejected(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('extends = "containment"\n[swarm]\nfollowers = 3\n')
    with pytest.raises(S.ScenarioError) as e:
        S.load(str(f))
    assert "'swarm'" in str(e.value)


# ---- neighbour graph ---------------------------------------------------------------------------
@pytest.mark.unit
@pytest.mark.parametrize("name", [n for n in S.builtin_names() if n != "swarm"])
def test_builtins_keep_all_to_all_followers(name):
    sc = S.load(name)
    assert sc.graph.follower_neighbours == "all"
    followers = [v.id for v in sc.vehicles if v.role == "follower"]
    for f in followers:
        assert set(followers) - {f} <= set(S.neighbours_of(sc, f))


def _follower_edges(sc: S.Scenario) -> int:
    return sum(len(ns) for ns in S.follower_graph(sc).values())


@pytest.mark.unit
def test_graph_sizes():
    n = 100
    base = [f"swarm.followers={n}"]
    assert _follower_edges(S.load("swarm", [*base, 'graph.follower_neighbours="all"'])) == n * (
        n - 1
    )
    ring = S.load("swarm", [*base, 'graph.follower_neighbours="ring"'])
    assert _follower_edges(ring) == 2 * n
    g = S.follower_graph(ring)
    assert g["auv1"] == ("auv2", "auv100") and g["auv50"] == ("auv49", "auv51")
    for k in (2, 4, 8):
        sc = S.load("swarm", [*base, 'graph.follower_neighbours="k_nearest"', f"graph.k={k}"])
        g = S.follower_graph(sc)
        e = _follower_edges(sc)
        assert n * k <= e <= 2 * n * k  # the symmetric closure of a k-nearest graph
        assert all(len(ns) >= k for ns in g.values())
        assert all(a in g[b] for a, ns in g.items() for b in ns)  # symmetric
    # a follower always hears its leaders; leaders hear only leaders
    sc = S.load("swarm", base)
    assert S.neighbours_of(sc, "auv5")[:4] == ("uav1", "uav2", "uav3", "uav4")
    assert S.neighbours_of(sc, "uav1") == ("uav2", "uav3", "uav4")
    # the whole fleet's shared subscriptions grow with edges, not N^2
    assert S.graph_edges(sc) < 10 * (n + 4)


@pytest.mark.unit
def test_k_nearest_on_a_grid_is_the_grid():
    sc = S.load("swarm", ["swarm.followers=16", "graph.k=4"])  # a 4 x 4 grid
    g = S.follower_graph(sc)
    # an interior follower's own 4 nearest are its grid mates; the symmetric closure adds the
    # followers (here corner / edge ones) that count it among theirs
    assert set(g["auv6"]) >= {"auv2", "auv5", "auv7", "auv10"}
    assert len(g["auv6"]) == 7  # + auv1, auv3, auv9: the corner / edge ones that pick it
    assert set(g["auv1"]) == {"auv2", "auv5", "auv6", "auv3"}  # ties: declaration order


# ---- K agents per process --------------------------------------------------------------------
def _run(out, k: int, extra=()) -> dict:
    r = run_zfleet(
        [
            "run",
            "swarm",
            "--set",
            "swarm.followers=8",
            "--duration",
            "2",
            "--out",
            str(out),
            "--no-report",
            "--agents-per-process",
            str(k),
            *extra,
        ],
        timeout=120,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert_no_orphans(out)
    return json.loads((out / "metrics.json").read_text())


@pytest.mark.system
def test_agents_per_process_matches_one_per_process(tmp_path):
    m4 = _run(tmp_path / "k4", 4)
    pids = json.loads((tmp_path / "k4" / "pids.json").read_text())
    assert set(pids) == {"world", "agents-0", "agents-1", "agents-2"}  # 12 vehicles, 4 a child
    assert m4["ticks"] == 100 and m4["late_commands"] == 0 and m4["collisions"] == 0
    assert len(m4["per_agent"]) == 12 and all(
        a.get("commands") == 100 for a in m4["per_agent"].values()
    )
    _run(tmp_path / "k1", 1)
    a = np.load(tmp_path / "k4" / "trajectories.npz")
    b = np.load(tmp_path / "k1" / "trajectories.npz")
    assert np.array_equal(a["position"], b["position"])
    assert np.array_equal(a["velocity"], b["velocity"])


@pytest.mark.system
def test_shared_session_gives_the_same_run(tmp_path):
    """--share-session: K agents of a process on one Zenoh session, each with its own
    entities and token; same lock-step trajectories as a session per agent."""
    m = _run(tmp_path / "shared", 4, ["--share-session"])
    assert m["ticks"] == 100 and m["late_commands"] == 0 and len(m["per_agent"]) == 12
    _run(tmp_path / "own", 4)
    a = np.load(tmp_path / "shared" / "trajectories.npz")
    b = np.load(tmp_path / "own" / "trajectories.npz")
    assert np.array_equal(a["position"], b["position"])


@pytest.mark.system
def test_agents_host_rejects_bad_ids():
    r = run_zfleet(
        ["agents", "--ids", "uav1,nope", "--scenario", "swarm", "--connect", "tcp/127.0.0.1:9"],
        timeout=60,
    )
    assert r.returncode == 2 and "nope" in r.stderr
    r = run_zfleet(
        ["agents", "--ids", "uav1,uav1", "--scenario", "swarm", "--connect", "tcp/127.0.0.1:9"],
        timeout=60,
    )
    assert r.returncode == 2


@pytest.mark.system
def test_agents_host_stops_on_sigterm(tmp_path):
    """No world: the host serves nothing; SIGTERM must still end every agent thread."""
    from zfleet.middleware.dds.session import free_port, open_router

    port = free_port()
    router, endpoints = open_router([f"tcp/127.0.0.1:{port}"])
    try:
        p = subprocess.Popen(
            [
                *ZFLEET,
                "agents",
                "--ids",
                "uav1,uav2,auv1",
                "--scenario",
                "swarm",
                "--connect",
                endpoints[0],
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        lines: list[str] = []
        assert p.stdout is not None
        for line in p.stdout:  # up once every agent logged its neighbours
            lines.append(line)
            if sum("neighbours [" in x for x in lines) == 3:
                break
        p.terminate()
        out, _ = p.communicate(timeout=30)
        assert p.returncode == 0, "".join(lines) + out
        assert out.count("stopped after tick -1") == 3
    finally:
        router.close()


def _agent_until_up(endpoint: str) -> subprocess.Popen:
    p = subprocess.Popen(
        [*ZFLEET, "agent", "--id", "uav1", "--scenario", "swarm", "--connect", endpoint],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    assert p.stdout is not None
    for line in p.stdout:
        if "neighbours [" in line:
            return p
    raise AssertionError(f"agent exited before it was up: {p.wait(timeout=10)}")


@pytest.mark.system
@pytest.mark.parametrize("how", ["world leaves", "router goes"])
def test_world_lost_says_whether_the_link_is_still_up(how):
    """Exit 3 either way; the log tells a world that left apart from a link this process lost
    (under overload every remote token vanishes at once: issue 9)."""
    from zfleet.middleware.dds.session import free_port, open_router, open_session
    from zfleet.middleware.fleet.keys import FleetKeys

    router, endpoints = open_router([f"tcp/127.0.0.1:{free_port()}"])
    world = open_session("client", connect=endpoints)
    p = None
    try:
        token = world.liveliness().declare_token(FleetKeys("default").alive("world", "world"))
        p = _agent_until_up(endpoints[0])
        time.sleep(2.0)  # the agent has seen the world's token
        if how == "world leaves":
            token.undeclare()
        else:
            router.close()
        out, _ = p.communicate(timeout=60)
        assert p.returncode == 3, out
        want = (
            "still reaches 1 router(s)" if how == "world leaves" else "lost its link to the router"
        )
        assert "world went away" in out and want in out, out
    finally:
        if p is not None and p.poll() is None:
            p.kill()
            p.wait(timeout=10)
        world.close()
        router.close()
