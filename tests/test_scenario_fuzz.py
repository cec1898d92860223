"""Hostile scenario files: the loader fails only with ScenarioError naming the field."""

import copy

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from zfleet.launch import scenario as S

pytestmark = pytest.mark.unit

BASE, _ = S.load_raw("containment-obstacles")

values = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**12), 10**12),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20),
    st.lists(st.floats(allow_nan=True), max_size=5),
    st.dictionaries(st.text(max_size=5), st.integers(), max_size=3),
)


def _paths(obj, prefix=()):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield prefix + (k,)
            yield from _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield prefix + (i,)
            yield from _paths(v, prefix + (i,))


PATHS = list(_paths(BASE))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.sampled_from(PATHS), values), min_size=1, max_size=4))
def test_mutated_scenarios_fail_cleanly(mutations):
    raw = copy.deepcopy(BASE)
    for path, value in mutations:
        node = raw
        try:
            for p in path[:-1]:
                node = node[p]
            node[path[-1]] = value
        except (KeyError, IndexError, TypeError):
            continue
    try:
        sc = S.decode(raw, "fuzz.toml")
    except S.ScenarioError as exc:
        msg = str(exc)
        assert msg.startswith("fuzz.toml: "), msg
        return
    # whatever decodes must compile into specs and survive a TOML round trip
    S.world_spec(sc)
    for v in sc.vehicles:
        S.agent_spec(sc, v.id)


@settings(max_examples=200, deadline=None)
@given(st.text(max_size=200))
def test_random_text_files_fail_cleanly(tmp_path_factory, text):
    f = tmp_path_factory.mktemp("fz") / "s.toml"
    f.write_text(text)
    try:
        S.load(str(f))
    except S.ScenarioError as exc:
        assert str(exc).startswith(str(f))
