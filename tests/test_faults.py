"""Fault plan maths: deterministic decisions, link patterns, partitions, tick selection."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zfleet.middleware.fleet.faults import MAX_TICK, Fault, FaultPlan, check_fault, fault_tick
from zfleet.middleware.fleet.tickstore import TickStore

pytestmark = pytest.mark.unit


def test_drop_is_deterministic_and_close_to_rate():
    plan = FaultPlan([Fault(kind="drop", links=("auv*->auv2",), rate=0.3)], seed=5)
    a = [plan.dropped("auv1", "auv2", k) for k in range(4000)]
    b = [FaultPlan(plan.faults, seed=5).dropped("auv1", "auv2", k) for k in range(4000)]
    assert a == b
    assert 0.25 < sum(a) / len(a) < 0.35
    assert not any(plan.dropped("auv2", "auv1", k) for k in range(100))  # pattern direction
    c = [FaultPlan(plan.faults, seed=6).dropped("auv1", "auv2", k) for k in range(4000)]
    assert a != c


def test_window_and_partition():
    plan = FaultPlan([Fault(kind="partition", agents=("uav1",), start=1.0, duration=2.0)], dt=0.01)
    assert not plan.dropped("uav1", "auv1", 99)
    assert plan.dropped("uav1", "auv1", 100) and plan.dropped("world", "uav1", 150)
    assert not plan.dropped("auv1", "auv2", 150)  # both outside the cut-off set
    assert not plan.dropped("uav1", "auv1", 300)


def test_delay_in_ticks():
    plan = FaultPlan([Fault(kind="delay", links=("a->b",), delay=0.05, jitter=0.0)], dt=0.01)
    assert plan.delay_ticks("a", "b", 10) == 5 and plan.delay_ticks("b", "a", 10) == 0


def test_tickstore_picks_delayed_or_previous_undropped_sample():
    plan = FaultPlan(
        [Fault(kind="drop", links=("a->me",), rate=1.0, start=0.05, duration=0.02)], dt=0.01
    )
    store = TickStore("me", ["a"], plan)
    for k in range(10):
        store.put("a", k, f"s{k}")
    assert store.pick("a", 4, timeout=0)[0] == "s4"
    assert store.wanted_tick("a", 5) == 4 and store.wanted_tick("a", 6) == 4
    assert store.pick("a", 6, timeout=0)[0] == "s4"
    assert store.pick("a", 7, timeout=0)[0] == "s7"


def test_tickstore_skips_ticks_never_produced():
    store = TickStore("me", ["a"], FaultPlan(), produced=lambda src, k: k % 2 == 0)
    store.put("a", 2, "two")
    assert store.wanted_tick("a", 3) == 2
    sample, on_time = store.pick("a", 3, timeout=5.0)  # must not wait for tick 3
    assert sample == "two" and on_time


@pytest.mark.parametrize(
    "fault,field",
    [
        (Fault(kind="drop"), "links"),
        (Fault(kind="crash"), "agents"),
        (Fault(kind="drop", links=("a-b",)), "links"),
        (Fault(kind="drop", links=("a->b",), rate=2.0), "rate"),
        (Fault(kind="freeze", agents=("a",)), "duration"),
    ],
)
def test_check_fault_names_the_field(fault, field):
    assert check_fault(fault).startswith(field)


def test_tickstore_has_all_and_lacking_agree_with_has():
    """The one-lock batch checks the agents and the world use when the plan is empty."""
    store = TickStore("me", ["a", "b", "c"])
    store.put("a", 4, "a4")
    store.put("b", 4, "b4")
    store.put("c", 3, "c3")
    for k in (3, 4, 5):
        want = [s for s in ("a", "b", "c") if not store.has(s, k)]
        assert store.lacking(["a", "b", "c"], k) == want
        assert store.has_all(["a", "b", "c"], k) == (not want)
    assert store.has_all(["a", "b"], 4) and store.has_all([], 9)
    assert store.lacking(["zz"], 4) == ["zz"]  # an unknown source never has anything
    assert store.wanted_tick("a", 4) == 4  # with an empty plan, the wanted tick is k itself


@settings(max_examples=300, deadline=None)
@given(
    k=st.integers(0, 10**7),
    dt=st.sampled_from([0.001, 0.002, 0.01, 0.02, 0.05, 0.1, 0.3]),
    frac=st.floats(1e-6, 1.0),
)
def test_fault_tick_is_the_first_tick_at_or_after_t(k, dt, frac):
    """A process fault at t = k * dt lands on k whatever the float rounding; anywhere in
    (k - 1) dt < t < k dt (beyond the billionth of a tick it tolerates) it lands on k too."""
    assert fault_tick(k * dt, dt) == k
    t = (k - 1 + frac) * dt if k else 0.0
    assert fault_tick(t, dt) == k
    assert fault_tick(-5.0, dt) == 0
    # a freeze of 1e308 s, an infinite start: a tick no run reaches, never an OverflowError
    assert fault_tick(1e308, dt) == fault_tick(float("inf"), dt) == MAX_TICK
    assert fault_tick(float("nan"), dt) == 0
