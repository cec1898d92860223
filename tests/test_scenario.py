"""Scenario loading: built-ins, overrides, and errors that name the file and field."""

import subprocess

import pytest

from zfleet.launch import scenario as S

from .conftest import ZFLEET


@pytest.mark.unit
@pytest.mark.parametrize("name", S.builtin_names())
def test_builtins_load_and_round_trip(name, tmp_path):
    sc = S.load(name)
    f = tmp_path / "s.toml"
    f.write_text(S.to_toml(sc))
    assert S.load(str(f)) == sc


@pytest.mark.unit
def test_six_paper_scenarios_exist():
    assert set(S.builtin_names()) >= {
        "formation",
        "formation-disturbed",
        "formation-obstacles",
        "containment",
        "containment-disturbed",
        "containment-obstacles",
    }
    f, c = S.load("formation-obstacles"), S.load("containment-obstacles")
    assert [v.kind for v in f.vehicles].count("auv") == 3 and len(f.obstacles) > 0
    assert [v.role for v in c.vehicles].count("leader") == 4
    assert [v.role for v in c.vehicles].count("follower") == 5


@pytest.mark.unit
def test_set_by_path_index_and_id():
    sc = S.load(
        "formation",
        [
            "clock.dt=0.02",
            "vehicles.auv2.tau=0.25",
            "vehicles.0.start=[1.0, 2.0, -3.0]",
            "environment.current=[0.1, 0.0, 0.0]",
        ],
    )
    assert sc.clock.dt == 0.02
    assert next(v for v in sc.vehicles if v.id == "auv2").tau == 0.25
    assert sc.vehicles[0].start == (1.0, 2.0, -3.0)
    assert sc.environment.current == (0.1, 0.0, 0.0)


def _bad(tmp_path, text):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(S.ScenarioError) as e:
        S.load(str(f))
    return str(e.value), str(f)


@pytest.mark.unit
def test_wrong_type_names_file_and_field(tmp_path):
    msg, f = _bad(tmp_path, 'extends = "formation"\n[clock]\ndt = "fast"\n')
    assert msg.startswith(f) and "clock.dt" in msg and "str" in msg


@pytest.mark.unit
def test_wrong_vector_length_names_vehicle(tmp_path):
    msg, f = _bad(
        tmp_path,
        'extends = "formation"\n[[vehicles]]\nid = "a"\nkind = "uav"\n'
        'role = "leader"\nstart = [1.0, 2.0]\n',
    )
    assert "vehicles[0] (a).start" in msg


@pytest.mark.unit
def test_unknown_field_and_unknown_leader(tmp_path):
    msg, _ = _bad(tmp_path, 'extends = "formation"\n[flocking]\nkcohh = 3.0\n')
    assert "kcohh" in msg
    msg, _ = _bad(
        tmp_path,
        'extends = "formation"\n[[vehicles]]\nid = "l"\nkind = "uav"\n'
        'role = "leader"\nstart = [0.0, 0.0, 0.0]\n[[vehicles]]\nid = "f"\n'
        'kind = "auv"\nrole = "follower"\nleader = "ghost"\n'
        "start = [0.0, 0.0, 0.0]\n",
    )
    assert "vehicles[1] (f).leader" in msg and "ghost" in msg


@pytest.mark.unit
def test_semantic_checks(tmp_path):
    msg, _ = _bad(tmp_path, 'extends = "formation"\nduration = -1.0\n')
    assert "'duration'" in msg and "-1.0" in msg
    msg, _ = _bad(
        tmp_path,
        'extends = "containment"\n[[vehicles]]\nid = "l"\nkind = "uav"\n'
        'role = "leader"\nstart = [0.0, 0.0, 0.0]\n[[vehicles]]\nid = "f"\n'
        'kind = "auv"\nrole = "follower"\nstart = [0.0, 0.0, 0.0]\n'
        "weights = { l = 0.5 }\n",
    )
    assert "weights" in msg and "sum to 1" in msg
    msg, _ = _bad(tmp_path, 'extends = "formation"\nfleet = "a/b"\n')
    assert "'fleet'" in msg
    msg, _ = _bad(tmp_path, 'extends = "formation"\nfleet = "a\\n"\n')  # a final newline
    assert "'fleet'" in msg


@pytest.mark.unit
def test_toml_syntax_error(tmp_path):
    msg, f = _bad(tmp_path, "name = \n")
    assert msg.startswith(f) and "TOML" in msg


@pytest.mark.system
def test_cli_validate_exit_code_2_no_traceback(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text('extends = "formation"\n[clock]\ndt = "fast"\n')
    r = subprocess.run([*ZFLEET, "validate", str(f)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and "clock.dt" in r.stderr and str(f) in r.stderr
    r = subprocess.run(
        [*ZFLEET, "validate", "formation"], capture_output=True, text=True, timeout=60
    )
    assert r.returncode == 0, r.stderr
    r = subprocess.run(
        [*ZFLEET, "run", "formation", "--set", "nonsense"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "dotted.path=value" in r.stderr


@pytest.mark.unit
def test_qos_per_topic_is_validated_and_compiled(tmp_path):
    sc = S.load("formation", ["qos.shared='sensor_data'", "qos.metrics='default'"])
    assert S.world_spec(sc).qos == {"shared": "sensor_data", "metrics": "default"}
    assert S.agent_spec(sc, "auv1").qos["shared"] == "sensor_data"
    msg, _ = _bad(tmp_path, 'extends = "formation"\n[qos]\nshared = "fastest"\n')
    assert "qos.shared" in msg and "fastest" in msg and "table6" in msg
    msg, _ = _bad(tmp_path, 'extends = "formation"\n[qos]\nvideo = "table6"\n')
    assert "qos.video" in msg and "unknown topic" in msg


PAPER = (
    "formation",
    "formation-disturbed",
    "formation-obstacles",
    "containment",
    "containment-disturbed",
    "containment-obstacles",
)


@pytest.mark.unit
@pytest.mark.parametrize("name", PAPER)
def test_paper_scenarios_run_the_papers_l1_by_default(name):
    """Issue 17: every agent of the six paper scenarios (the demo is containment-obstacles)
    builds the modified L1 law with the paper's gamma = 1e4, k = 1e3 and tau = 0.1 s."""
    from zfleet.agents.factory import build_controller
    from zfleet.agents.l1 import L1Law

    sc = S.load(name)
    specs = [S.agent_spec(sc, v.id) for v in sc.vehicles]
    assert {s.controller.law for s in specs} == {"l1"} and {s.tau for s in specs} == {0.1}
    if name == "containment-obstacles":  # the demo: build its law once (scipy, the L1 check)
        law = build_controller(specs[-1]).law
        assert isinstance(law, L1Law), type(law)
        p = law.params
        assert (p.gamma1, p.gamma2, p.gamma3, p.k, p.tau) == (1e4, 1e4, 1e4, 1e3, 0.1)
    # --controller still swaps the law for a comparison run
    base = S.load(name, ["controller.law='baseline'"])
    assert {S.agent_spec(base, v.id).controller.law for v in base.vehicles} == {"baseline"}
