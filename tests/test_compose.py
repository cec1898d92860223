"""`zfleet compose`: committed demo files match the generator, and pass the compose-spec schema.

The files are checked against the compose-spec JSON schema vendored in docker/compose-spec.json
(compose-spec/compose-spec, schema/compose-spec.json, commit
00655e2222608fa6eaecdf12ac5195889ca2244a, Apache-2.0), by `zfleet.launch.compose.lint` for what
the schema cannot say, and by `docker-compose config` (compose v1, file format 2.4) and
`docker compose config` (v2) where installed. The TLS snippets and make-certs.sh are exercised
with a real Zenoh router and clients. tests/test_docker.py runs the files on a Docker engine.
"""

from __future__ import annotations

import functools
import json
import re
import shutil
import subprocess
import threading
import time
from pathlib import Path

import pytest

from zfleet.launch.compose import Paths, build_compose, lint, parse_text, render, render_env

from .conftest import run_zfleet

pytestmark = pytest.mark.xdist_group("compose-certs")  # its module-scoped certificates

ROOT = Path(__file__).resolve().parent.parent
DOCKER = ROOT / "docker"
DEMOS = {"compose.formation.yml": "formation", "compose.containment.yml": "containment-obstacles"}


@pytest.mark.unit
@pytest.mark.parametrize("filename", sorted(DEMOS))
def test_committed_demo_matches_generator(filename):
    fresh = render(build_compose(DEMOS[filename], paths=Paths(ROOT, DOCKER, absolute=False)))
    committed = (DOCKER / filename).read_text()
    assert fresh == committed, (
        f"docker/{filename} drifted from the generator; regenerate it with: "
        f"zfleet compose {DEMOS[filename]} -o docker/{filename}"
    )


@pytest.mark.unit
def test_output_is_deterministic_and_parses():
    a, b = render(build_compose("formation")), render(build_compose("formation"))
    assert a == b
    doc = parse_text(a)
    assert list(doc["services"]) == sorted(doc["services"])
    assert set(doc["services"]) == {"router", "world", "observer", "uav1", "auv1", "auv2", "auv3"}


def _schema_validator():
    jsonschema = pytest.importorskip("jsonschema")
    schema = json.loads((DOCKER / "compose-spec.json").read_text())
    jsonschema.Draft7Validator.check_schema(schema)
    return jsonschema.Draft7Validator(schema)


@pytest.mark.unit
@pytest.mark.parametrize("tls", [False, True], ids=["tcp", "tls"])
@pytest.mark.parametrize("scenario", ["formation", "containment-obstacles", "formation-disturbed"])
def test_generated_files_pass_compose_schema_and_lint(scenario, tls):
    validator = _schema_validator()
    doc = parse_text(render(build_compose(scenario, tls=tls)))
    errors = [f"{'/'.join(map(str, e.path))}: {e.message}" for e in validator.iter_errors(doc)]
    assert not errors, errors
    assert lint(doc) == []


@pytest.mark.unit
def test_schema_and_lint_catch_mistakes():
    validator = _schema_validator()
    doc = build_compose("formation")
    doc["services"]["world"]["depends_on"]["router"]["condition"] = "healthy"
    assert list(validator.iter_errors(doc))
    doc = build_compose("formation")
    doc["services"]["auv1"]["depends_on"]["ghost"] = {"condition": "service_started"}
    del doc["services"]["router"]["healthcheck"]
    doc["services"]["world"]["volumes"] = ["scratch:/data"]
    problems = lint(doc)
    assert any("ghost" in p for p in problems)
    assert any("no healthcheck" in p for p in problems)
    assert any("'scratch'" in p for p in problems)


@pytest.mark.unit
def test_fleet_structure_and_endpoints():
    doc = build_compose("containment-obstacles")
    s = doc["services"]
    assert s["router"]["command"] == ["router", "--listen", "tcp/0.0.0.0:7447"]
    assert s["router"]["healthcheck"]["test"][:3] == ["CMD", "python", "-c"]
    assert s["router"]["restart"] == "unless-stopped"
    assert s["world"]["depends_on"] == {"router": {"condition": "service_healthy"}}
    agents = [n for n in s if n not in ("router", "world", "observer")]
    assert len(agents) == 9
    for name in [*agents, "world", "observer"]:
        cmd = s[name]["command"]
        assert cmd[cmd.index("--connect") + 1] == "${ZFLEET_ROUTER:-tcp/router:7447}", name
        assert s[name]["pull_policy"] == "never"
    for name in agents:
        cmd = s[name]["command"]
        assert cmd[:3] == ["agent", "--id", name]
        assert "${FLEET:-default}" in cmd and "${SEED:-1}" in cmd
        assert s[name]["depends_on"]["world"] == {"condition": "service_started"}
    assert s["observer"]["command"][:3] == ["observe", "--fleet", "${FLEET:-default}"]
    assert s["observer"]["command"][-2:] == ["--save", "/data/containment-obstacles.rrd"]
    assert "runs:/data" in s["observer"]["volumes"] and "runs:/data" in s["world"]["volumes"]


@pytest.mark.system
def test_env_file_and_scenario_file(tmp_path):
    toml = tmp_path / "mine.toml"
    toml.write_text('extends = "formation"\nname = "mine"\nfleet = "blue"\nseed = 42\n')
    out, env = tmp_path / "c.yml", tmp_path / ".env"
    r = run_zfleet(["compose", str(toml), "-o", str(out), "--env-file", str(env)], timeout=60)
    assert r.returncode == 0, r.stderr
    doc = parse_text(out.read_text())
    assert env.read_text().splitlines()[1:] == [
        "DURATION=60",
        "FLEET=blue",
        "ROUTER_PUBLISH=7447",
        "SEED=42",
        "ZFLEET_ROUTER=tcp/router:7447",
    ]
    assert render_env(doc) == env.read_text()
    # a scenario file is written resolved next to the compose file and mounted read-only
    side = tmp_path / "c.scenario.toml"
    assert 'name = "mine"' in side.read_text() and "extends" not in side.read_text()
    world = doc["services"]["world"]
    assert "./c.scenario.toml:/etc/zfleet/scenario.toml:ro" in world["volumes"]
    assert world["command"][world["command"].index("--scenario") + 1] == (
        "/etc/zfleet/scenario.toml"
    )
    bad = run_zfleet(["compose", str(tmp_path / "nope.toml")], timeout=60)
    assert bad.returncode == 2 and "nope.toml" in bad.stderr


@pytest.mark.unit
def test_tls_variant_uses_snippets_and_certs():
    doc = build_compose("formation", tls=True)
    s = doc["services"]
    assert s["router"]["command"][:3] == ["router", "--listen", "tls/0.0.0.0:7447"]
    assert "./docker/zenoh-router-tls.json5:/etc/zfleet/zenoh.json5:ro" in s["router"]["volumes"]
    assert "./docker/zenoh-client-tls.json5:/etc/zfleet/zenoh.json5:ro" in s["observer"]["volumes"]
    for name, svc in s.items():
        assert "./docker/certs:/etc/zfleet/certs:ro" in svc["volumes"], name
        assert svc["command"][-2:] == ["--zenoh-config", "/etc/zfleet/zenoh.json5"], name
    assert "${ZFLEET_ROUTER:-tls/router:7447}" in s["auv1"]["command"]
    for f in ("zenoh-router-tls.json5", "zenoh-client-tls.json5"):
        assert (DOCKER / f).is_file()


@pytest.mark.unit
def test_format_is_one_both_composes_read():
    for scenario in DEMOS.values():
        doc = build_compose(scenario, tls=True)
        assert doc["version"] == "2.4"
        # v1 rejects these (top-level name, configs); a project name is given with -p
        assert not {"name", "configs"} & set(doc)
        assert all("configs" not in svc for svc in doc["services"].values())


@functools.cache
def _composes() -> list[list[str]]:
    """The compose CLIs installed here: v1 (docker-compose) and v2 (docker compose)."""
    found = []
    if shutil.which("docker-compose"):
        found.append(["docker-compose"])
    if (
        shutil.which("docker")
        and subprocess.run(
            ["docker", "compose", "version"], capture_output=True, timeout=180
        ).returncode
        == 0
    ):
        found.append(["docker", "compose"])
    if not found:
        print(
            "no docker-compose (v1) nor docker compose (v2) installed: only the schema "
            "checks the files"
        )
    return found


def _config_context(compose: list[str], path: Path) -> Path:
    """Run ``config`` of a compose CLI on ``path``; the router's build context it resolved."""
    # generous: docker-compose 1.29 is a Python program that starts slowly on a busy machine
    r = subprocess.run(
        [*compose, "-p", "zfleet-test", "-f", str(path), "config"],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert r.returncode == 0, f"{' '.join(compose)} config {path}: {r.stderr}"
    # compose prints YAML; the context line is all this needs (no YAML library in the venv)
    found = re.findall(r"^\s+context: (.+)$", r.stdout, re.M)
    assert len(found) == 1, r.stdout
    return Path(found[0].strip().strip("'\""))


@pytest.mark.system
@pytest.mark.parametrize("filename", sorted(DEMOS))
def test_installed_composes_accept_demo(filename):
    composes = _composes()
    if not composes:
        pytest.skip("no compose CLI installed (docker-compose v1 / docker compose v2)")
    for compose in composes:
        assert _config_context(compose, DOCKER / filename) == ROOT


@pytest.mark.system
@pytest.mark.parametrize("tls", [False, True], ids=["tcp", "tls"])
def test_paths_resolve_from_any_output_folder(tmp_path, tls):
    """A file written elsewhere builds from the repository and mounts docker/'s files."""
    toml = tmp_path / "mine.toml"
    toml.write_text('extends = "formation"\nname = "mine"\n')
    validator = _schema_validator()
    for out, extra in (
        (tmp_path / "deep" / "er" / "c.yml", []),
        (tmp_path / "abs.yml", ["--context", str(ROOT)]),
    ):
        args = ["compose", str(toml), "-o", str(out), *(["--tls"] if tls else []), *extra]
        r = run_zfleet(args, timeout=60)
        assert r.returncode == 0, r.stderr
        doc = parse_text(out.read_text())
        assert not list(validator.iter_errors(doc)) and lint(doc) == []
        ctx = doc["services"]["router"]["build"]["context"]
        assert Path(ctx).is_absolute() == bool(extra)
        assert (out.parent / ctx).resolve() == ROOT
        hosts = {
            v.split(":", 1)[0]
            for svc in doc["services"].values()
            for v in svc.get("volumes", [])
            if v.startswith((".", "/"))
        }
        for h in hosts:  # every mounted host path exists where compose will look
            target = (out.parent / h).resolve()
            assert target.exists() or target.name == "certs", h
        side = out.with_name(out.stem + ".scenario.toml")
        assert any((out.parent / h).resolve() == side.resolve() for h in hosts)
        if tls:
            assert any(
                (out.parent / h).resolve() == DOCKER / "zenoh-router-tls.json5" for h in hosts
            )
        for compose in _composes():
            assert _config_context(compose, out) == ROOT


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    if shutil.which("openssl") is None:
        pytest.skip("openssl not installed")
    out = tmp_path_factory.mktemp("certs")
    r = subprocess.run(
        ["sh", str(DOCKER / "make-certs.sh"), str(out), "IP:10.77.0.1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    return out


@pytest.mark.system
def test_make_certs(certs):
    for f in (
        "ca.pem",
        "ca-key.pem",
        "router.pem",
        "router-key.pem",
        "client.pem",
        "client-key.pem",
    ):
        assert (certs / f).is_file(), f
    san = subprocess.run(
        ["openssl", "x509", "-in", str(certs / "router.pem"), "-noout", "-ext", "subjectAltName"],
        capture_output=True,
        text=True,
    ).stdout
    assert "DNS:router" in san and "10.77.0.1" in san


def _local_config(certs: Path, name: str) -> Path:
    """A copy of a docker/ TLS snippet whose certificate paths point at ``certs``."""
    path = certs / name
    path.write_text((DOCKER / name).read_text().replace("/etc/zfleet/certs", str(certs)))
    return path


@pytest.mark.system
def test_tls_snippets_work_with_zenoh(certs):
    from zfleet.middleware.dds.session import free_port, open_session

    ep = f"tls/localhost:{free_port()}"
    router = open_session(
        "router", listen=[ep], config_file=_local_config(certs, "zenoh-router-tls.json5")
    )
    client_cfg = _local_config(certs, "zenoh-client-tls.json5")
    sessions = []
    try:
        sub_s = open_session("client", connect=[ep], config_file=client_cfg)
        pub_s = open_session("client", connect=[ep], config_file=client_cfg)
        sessions += [sub_s, pub_s]
        got = threading.Event()
        sub = sub_s.declare_subscriber("zfleet/tls-test", lambda _s: got.set())
        deadline = time.monotonic() + 10
        while not got.is_set() and time.monotonic() < deadline:
            pub_s.put("zfleet/tls-test", b"hello")
            got.wait(0.1)
        sub.undeclare()
        assert got.is_set(), "no sample over mutual TLS"
        # mutual TLS: a client without a certificate is refused
        with pytest.raises(Exception):  # noqa: B017 - zenoh raises ZError
            sessions.append(
                open_session(
                    "client",
                    connect=[ep],
                    overrides={
                        "transport/link/tls/root_ca_certificate": str(certs / "ca.pem"),
                        "connect/timeout_ms": 1500,
                    },
                )
            )
    finally:
        for s in sessions:
            s.close()
        router.close()


@pytest.mark.unit
def test_vehicle_named_like_a_service_is_refused(tmp_path):
    import tomli_w

    from zfleet.launch.scenario import ScenarioError, load_raw

    raw, _ = load_raw("formation")
    raw["vehicles"][1]["id"] = "world"
    bad = tmp_path / "bad.toml"
    bad.write_text(tomli_w.dumps(raw))
    with pytest.raises(ScenarioError, match="clash with compose service names"):
        build_compose(str(bad))


@pytest.mark.unit
@pytest.mark.parametrize("tls", [False, True], ids=["tcp", "tls"])
def test_service_commands_parse_with_the_real_cli(tls):
    """Every container command (variables at their defaults) is accepted by `zfleet`'s parser."""
    from zfleet.launch.cli import build_parser

    parser = build_parser()
    for name, svc in build_compose("containment-obstacles", tls=tls)["services"].items():
        argv = [re.sub(r"\$\{[A-Z_]+:-([^}]*)\}", r"\1", a) for a in svc["command"]]
        args = parser.parse_args(argv)
        assert args.verb == argv[0], name
