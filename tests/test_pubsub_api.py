"""The typed pub/sub API (issue 20.3): ``node.publisher(key, Type, qos)``, rclpy's one callback
signature in ``node.subscription``, and the reader pipeline built once from the profile."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from zfleet.middleware.dds import reader_policies as rp
from zfleet.middleware.dds.node import _positional_params, _publisher_args
from zfleet.middleware.dds.qos import (
    Durability,
    History,
    Liveliness,
    Ownership,
    QoSProfile,
    Reliability,
)
from zfleet.middleware.fleet.messages import SharedState
from zfleet.middleware.fleet.topics import TABLE6

from .conftest import wait_until


def _st(k: int) -> SharedState:
    return SharedState(k=k, t=k * 0.01, id="a", position=(0.0, 0.0, 0.0), velocity=(0, 0, 0))


@pytest.mark.unit
def test_publisher_arguments_both_forms_and_a_bad_one_named():
    assert _publisher_args("k", (TABLE6,), None) == (None, TABLE6, None)
    cb = print
    assert _publisher_args("k", (SharedState, TABLE6, cb), None) == (SharedState, TABLE6, cb)
    with pytest.raises(TypeError, match=r"Node.publisher\('k', ...\).*got \('int',\)"):
        _publisher_args("k", (3,), None)
    with pytest.raises(TypeError, match="msgspec.Struct"):
        _publisher_args("k", (dict, TABLE6), None)


@pytest.mark.unit
def test_callback_arity_chooses_the_form():
    def two(msg, info):
        return None

    assert _positional_params(lambda m: None) == 1
    assert _positional_params(two) == 2
    assert _positional_params(lambda *a: None) == 2


profiles = st.builds(
    QoSProfile,
    reliability=st.sampled_from(list(Reliability)),
    durability=st.sampled_from(list(Durability)),
    history=st.sampled_from(list(History)),
    depth=st.integers(1, 5),
    ownership=st.sampled_from(list(Ownership)),
    deadline=st.one_of(st.none(), st.floats(0.1, 2.0)),
    lifespan=st.one_of(st.none(), st.floats(0.1, 2.0)),
    liveliness=st.sampled_from(list(Liveliness)),
    lease=st.one_of(st.none(), st.floats(0.5, 2.0)),
)


@pytest.mark.system
# One router for every example (the fixture); each example has its own node, closed after it.
@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(qos=profiles, with_info=st.booleans())
def test_pipeline_holds_exactly_the_profiles_policies(fleet, qos, with_info):
    """Each policy of the profile is one object in the pipeline, in the documented order;
    a profile with none has an empty pipeline and takes the fast path."""
    client, _ = fleet
    node = client("p")
    sub = node.subscriber(
        "zfleet/t/pipe/a",
        SharedState,
        qos,
        lambda m, k: None,
        info_callback=(lambda m, i: None) if with_info else None,
    )
    try:
        kinds = [type(f) for f in sub._pipeline.filters + sub._pipeline.keepers]
        keep_last = qos.history is History.KEEP_LAST
        lease = qos.liveliness is Liveliness.MANUAL_BY_TOPIC and qos.lease is not None
        exclusive = qos.ownership is Ownership.EXCLUSIVE
        volatile = sub.advanced and qos.durability is Durability.VOLATILE
        policies = {
            rp.Volatile: volatile,
            rp.Lease: lease,
            rp.Exclusive: exclusive,
            rp.KeepLast: keep_last,
            rp.Deadline: qos.deadline is not None,
            rp.Clock: lease or exclusive or qos.deadline is not None,
        }
        for kind, present in policies.items():
            assert (kind in kinds) == present, (kind, qos)
        plain = not (with_info or volatile or any(policies.values()))
        assert sub._plain == plain
        # the slow path of a plain reader: only what a writer's lifespan or an incompatible
        # writer needs
        order = [
            rp.Incompatible,
            rp.SourceTime,
            rp.Volatile,
            rp.Lifespan,
            rp.Clock,
            rp.Lease,
            rp.Exclusive,
        ]
        filters = [type(f) for f in sub._pipeline.filters]
        assert filters == [k for k in order if k in filters]
        assert filters[:2] == [rp.Incompatible, rp.SourceTime] and rp.Lifespan in filters
    finally:
        node.close()


@pytest.mark.system
def test_typed_publisher_and_both_callback_forms(fleet):
    client, _ = fleet
    a, b = client("a"), client("b")
    msgs, infos = [], []
    b.subscription("zfleet/t/api/a", SharedState, TABLE6, msgs.append)
    b.subscription("zfleet/t/api/a", SharedState, TABLE6, lambda m, i: infos.append((m.k, i)))
    pub = a.publisher("zfleet/t/api/a", SharedState, TABLE6)
    assert pub.msg_type is SharedState
    assert wait_until(lambda: any(v[0] == "r" for v in a._known.values()), 5.0)
    for k in range(3):
        assert pub.put(_st(k))
    assert wait_until(lambda: len(msgs) == 3 and len(infos) == 3, 5.0)
    assert [m.k for m in msgs] == [0, 1, 2]
    assert [k for k, _ in infos] == [0, 1, 2]
    info = infos[0][1]
    assert info.key == "zfleet/t/api/a" and info.writer == pub.id
    assert info.source_time is not None
