"""Obstacles are never entered (issue 17 item 2), through the real processes: ``zfleet run`` in
lock-step with the quadrotor and MARES models, metrics.json from the world's ground truth.

The regression: issue 17's geometry, three leaders and an obstacle on a follower's lane; the
field alone drives the follower ~0.6 m into it (both laws), the filter keeps it out and says
that it held it off. Then generated cases (bench.safety.build_case) with the scenario's
default law and with ``--controller l1``.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor

import pytest
from hypothesis import HealthCheck, given, note, settings
from hypothesis import strategies as st

from bench.safety import cases, run_case, safety_counts, sweep_case, to_toml
from tests.conftest import assert_no_orphans

pytestmark = pytest.mark.system

# Three UAV leaders in a triangle, three AUVs at convex weights; auv3's lane (the leaders'
# centroid + (-3.2, -2.8)) runs 0.1 m beside the axis of a 1 m pillar.
TRI_LANE = {
    "name": "tri-lane",
    "task": "containment",
    "duration": 15.0,
    "seed": 1,
    "path": {"waypoints": [[0.0, 0.0], [40.0, 0.0]], "speed": 0.5, "start_time": 2.0},
    "vehicles": [
        {
            "id": "uav1",
            "kind": "uav",
            "role": "leader",
            "offset": [8.0, 0.0, 0.0],
            "start": [8.0, 0.0, -10.0],
        },
        {
            "id": "uav2",
            "kind": "uav",
            "role": "leader",
            "offset": [-6.0, 7.0, 0.0],
            "start": [-6.0, 7.0, -10.0],
        },
        {
            "id": "uav3",
            "kind": "uav",
            "role": "leader",
            "offset": [-6.0, -7.0, 0.0],
            "start": [-6.0, -7.0, -10.0],
        },
        {
            "id": "auv1",
            "kind": "auv",
            "role": "follower",
            "start": [-1.33, 0.0, 5.0],
            "weights": {"uav1": 0.3333, "uav2": 0.3333, "uav3": 0.3334},
        },
        {
            "id": "auv2",
            "kind": "auv",
            "role": "follower",
            "start": [-3.0, 3.5, 5.0],
            "weights": {"uav1": 0.2, "uav2": 0.6, "uav3": 0.2},
        },
        {
            "id": "auv3",
            "kind": "auv",
            "role": "follower",
            "start": [-3.0, -3.5, 5.0],
            "weights": {"uav1": 0.2, "uav2": 0.2, "uav3": 0.6},
        },
    ],
    "obstacles": [{"shape": "cylinder", "center": [3.0, -2.7, 0.0], "radius": 1.0}],
}


def _run(tmp_path, sc, name, extra=()):
    m = run_case(sc, tmp_path / name, tuple(extra), timeout=240)
    assert_no_orphans(tmp_path / name / "run")
    assert m["complete"] and m["ticks"] == round(sc["duration"] / 0.01)
    return m


def test_issue_17_follower_no_longer_drives_into_the_obstacle_on_its_lane(tmp_path):
    off = _run(tmp_path, TRI_LANE, "off", ["--set", "flocking.safety=off"])
    assert off["per_agent"]["auv3"]["min_clearance_m"] < -0.3  # the failure, reproduced
    assert off["collisions"] >= 1
    on = _run(tmp_path, TRI_LANE, "cbf")
    assert on["collisions"] == 0 and on["min_clearance_m"] > 0.0
    auv3 = on["per_agent"]["auv3"]
    # MARES' radius is in the margin: it stays out by more than that
    assert auv3["min_clearance_m"] > 0.75
    assert auv3["counters"]["safety_held_ticks"] > 0  # its desired point crossed the pillar


# The sweep's cases (python -m bench.safety --seed 0 --controller l1) where, before the pair
# barrier, a follower going round an obstacle passed within collision_distance_m (0.5 m) of a
# neighbour: case -> (vehicles, obstacles) of the draw, the pair and its min separation then.
PAIR_CASES = {
    11: (16, 2, "auv4-auv7 0.245 m"),
    56: (11, 3, "auv1-auv6 0.472 m"),
    85: (11, 1, "auv1-auv6 0.221 m"),
    110: (10, 4, "auv1-auv2 0.369 m"),
}


@pytest.mark.timeout(600)
def test_followers_going_round_an_obstacle_keep_clear_of_their_neighbours(tmp_path):
    """The four cases of the 200-case sweep with a vehicle pair within 0.5 m under the filter,
    through the real processes (14 s, L1, two at a time): now 0 collisions, no obstacle
    entered, and every pair of MARES keeps the sum of their radii (1.5 m) between centres."""

    def one(c: int) -> tuple[int, dict]:
        sc = sweep_case(0, c)
        n_veh, n_obs, _ = PAIR_CASES[c]
        assert (len(sc["vehicles"]), len(sc["obstacles"])) == (n_veh, n_obs), "not the draw"
        return c, _run(tmp_path, sc, f"case{c:03d}", ["--controller", "l1"])

    with ThreadPoolExecutor(2) as pool:
        runs = dict(pool.map(one, sorted(PAIR_CASES)))
    for c, m in runs.items():
        why = (c, PAIR_CASES[c], m["min_separation_m"], m["safety"])
        assert m["collisions"] == 0, why
        assert m["min_clearance_m"] > 0.0, why
        assert m["min_separation_m"] > 2 * 0.75, why
        assert safety_counts(m).get("safety_pair_ticks", 0) > 0, why


# The suite's generated cases: short (5 s: the strategy puts every obstacle where the fleet
# goes in the run, its surface >= 1.5 m from every start, so margins bind early), lock-step, every
# agent in one process on a shared session (bench.safety.run_case), two fleets at a time (a
# lock-step run keeps about half a core busy: it waits on its own round trips). Derandomized:
# CI draws the same cases every run.
SUITE_CASES = int(os.environ.get("ZFLEET_SAFETY_CASES", "24"))
SUITE_PARALLEL = max(1, int(os.environ.get("ZFLEET_SAFETY_PARALLEL", "2")))
SUITE_DURATION = 5.0


@pytest.mark.timeout(120 + 60 * SUITE_CASES)  # the whole draw is one test item
@settings(
    max_examples=max(1, SUITE_CASES // SUITE_PARALLEL),
    deadline=None,
    derandomize=True,
    database=None,  # two fleets are a large input by nature (large_base_example)
    suppress_health_check=[
        HealthCheck.function_scoped_fixture,
        HealthCheck.too_slow,
        HealthCheck.large_base_example,
    ],
)
@given(
    batch=st.lists(
        st.tuples(cases(duration=SUITE_DURATION), st.sampled_from([None, "l1"])),
        min_size=SUITE_PARALLEL,
        max_size=SUITE_PARALLEL,
        unique_by=lambda job: (to_toml(job[0]), job[1]),
    )
)
def test_generated_fleets_never_enter_an_obstacle(tmp_path_factory, batch):
    """Drawn cases (3-6 leaders on a path, 3-12 followers, 1-4 obstacles on lanes / in the
    hull / on the leaders' path, a current <= 0.3 m/s), each with the scenario's default law or
    ``--controller l1``: 0 collisions, clearance > 0. ``ZFLEET_SAFETY_CASES`` (default 24)
    cases of 5 s, ``ZFLEET_SAFETY_PARALLEL`` (default 2) fleets at a time; bench/safety.py
    runs 200 of 14 s and the field alone on each."""
    for sc, controller in batch:
        note(f"case (--controller {controller or 'default'}):\n{to_toml(sc)}")

    def one(job: tuple[dict, str | None, object]) -> dict:
        sc, controller, tmp = job
        extra = ["--controller", controller] if controller else []
        return _run(tmp, sc, "case", extra)

    jobs = [(sc, c, tmp_path_factory.mktemp("case")) for sc, c in batch]
    with ThreadPoolExecutor(len(jobs)) as pool:
        runs = list(pool.map(one, jobs))
    for (sc, controller), m in zip(batch, runs, strict=True):
        worst = min(m["per_agent"].items(), key=lambda kv: kv[1]["min_clearance_m"])
        why = (controller, to_toml(sc), worst)
        assert m["collisions"] == 0, why
        assert m["min_clearance_m"] > 0.0, why
        assert math.isfinite(m["formation_rms_m"]), why
        assert not safety_counts(m).get("safety_infeasible_ticks"), why
