"""``zfleet compose``: a docker compose file for any scenario, one container per process.

The file has a router service (``zfleet router --listen tcp/0.0.0.0:7447``), the world server,
one service per vehicle and an observer that saves the run as an ``.rrd`` file in the ``runs``
volume. Every Zenoh client knows only the router's endpoint, ``${ZFLEET_ROUTER}`` (default
``tcp/router:7447``, the router's compose service name), so the same file splits a fleet across
machines, or across compose projects on one engine: set ``ZFLEET_ROUTER=tcp/<router>:7447``
where only agents run.

The format is compose file format 2.4 (``depends_on`` with health conditions, healthcheck
``start_period``), which Debian's docker-compose 1.29 (compose v1) and compose v2 both run: no
top-level ``name`` (pass ``-p PROJECT``), no ``configs`` (files are read-only bind mounts). Output
is JSON, which is valid YAML (YAML 1.2 is a superset of JSON): no YAML library is needed and the
text is deterministic (sorted keys, fixed indentation), so a committed file can be compared with
a fresh one (``tests/test_compose.py``).

Paths in the file (the build context, the TLS snippets and ``certs/`` of ``docker/``, a
scenario file) are relative to where the file is written, as compose resolves them against the
file's folder; ``--context REPO`` makes them absolute instead.

``--tls`` switches the router to ``tls/0.0.0.0:7447`` with mutual TLS: certificates come from
``docker/make-certs.sh`` (``docker/certs``), Zenoh settings from ``zenoh-router-tls.json5`` and
``zenoh-client-tls.json5``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from pathlib import Path
from typing import Any

from zfleet.middleware.fleet.exitcodes import ExitCode
from zfleet.middleware.fleet.faults import SELF_CRASH_ENV

from .scenario import Scenario, ScenarioError, builtin_names, load, to_toml

ROUTER_PORT = 7447
RESERVED = ("observer", "router", "world")  # service names that are not vehicles
IMAGE = "zfleet:latest"
DATA_DIR = "/data"
CERTS_DIR = "/etc/zfleet/certs"
ZENOH_CONFIG = "/etc/zfleet/zenoh.json5"
SCENARIO_FILE = "/etc/zfleet/scenario.toml"
ROUTER_TLS_CONFIG = "zenoh-router-tls.json5"
CLIENT_TLS_CONFIG = "zenoh-client-tls.json5"
FILE_FORMAT = "2.4"  # the newest format compose v1 reads; compose v2 accepts it too

# Healthchecks run inside the image, which has Python but no curl/nc.
ROUTER_HEALTH = f"import socket; socket.create_connection(('127.0.0.1', {ROUTER_PORT}), 2).close()"
# PID 1 is the zfleet process (exec-form ENTRYPOINT): unhealthy when zombie or stopped.
ALIVE_HEALTH = (
    "import sys; s = open('/proc/1/stat').read().rsplit(')', 1)[1].split()[0]; sys.exit(s in 'ZTt')"
)


def _project_name(name: str) -> str:
    """A compose project name (lowercase letters, digits, '-', '_') from a scenario name."""
    return "zfleet-" + (re.sub(r"[^a-z0-9_-]+", "-", name.lower()).strip("-") or "scenario")


def _is_builtin(source: str) -> bool:
    return source in builtin_names() and not Path(source).is_file()


def variables(sc: Scenario, tls: bool = False) -> dict[str, str]:
    """The compose variables the file uses, with their defaults (also the ``.env`` content)."""
    scheme = "tls" if tls else "tcp"
    return {
        "DURATION": f"{sc.duration:g}",
        "FLEET": sc.fleet,
        "ROUTER_PUBLISH": str(ROUTER_PORT),
        "SEED": str(sc.seed),
        "ZFLEET_ROUTER": f"{scheme}/router:{ROUTER_PORT}",
    }


class Paths:
    """Host paths as the compose file spells them: relative to the file's folder, or absolute.

    ``context`` is the repository root (the build context, which holds ``docker/``).
    """

    def __init__(self, context: Path, out_dir: Path | None, absolute: bool) -> None:
        self.context = context.resolve()
        self.out_dir = (out_dir or Path.cwd()).resolve()
        self.absolute = absolute

    def __call__(self, target: Path) -> str:
        target = target.resolve()
        if self.absolute:
            return str(target)
        rel = os.path.relpath(target, self.out_dir)
        return rel if rel.startswith("..") else "./" + rel if rel != "." else "."

    @property
    def docker(self) -> Path:
        return self.context / "docker"


def find_context() -> Path | None:
    """The repository root: the first folder holding ``docker/Dockerfile`` from the working
    directory up, else the source tree this module runs from (an editable install)."""
    cwd = Path.cwd().resolve()
    for cand in (cwd, *cwd.parents, Path(__file__).resolve().parent.parent):
        if (cand / "docker" / "Dockerfile").is_file():
            return cand
    return None


def default_paths(out_dir: Path | None = None, context: Path | None = None) -> Paths:
    """Paths for a file written into ``out_dir`` (None: the working directory, for stdout);
    ``context`` given: absolute paths to it."""
    if context is not None:
        if not (context / "docker" / "Dockerfile").is_file():
            raise ScenarioError(f"--context {context}: no docker/Dockerfile there")
        return Paths(context, out_dir, absolute=True)
    found = find_context()
    if found is None:
        raise ScenarioError(
            "no docker/Dockerfile in the working directory or above: run from "
            "the zfleet repository or pass --context REPO"
        )
    return Paths(found, out_dir, absolute=False)


def build_compose(
    source: str, tls: bool = False, paths: Paths | None = None, scenario_file: Path | None = None
) -> dict[str, Any]:
    """The compose document (a plain dict) for a built-in scenario name or a TOML file.

    A built-in is referred to by name (the image ships the built-ins); a file is mounted
    read-only from ``scenario_file`` (where :func:`cmd_compose` writes it, resolved, next to
    the compose file; default the source file itself). ``paths`` spells host paths (default:
    relative to the working directory).
    """
    paths = paths or default_paths()
    sc = load(source)
    clash = sorted({v.id for v in sc.vehicles} & set(RESERVED))
    if clash:
        raise ScenarioError(
            f"{source}: vehicle id(s) {', '.join(clash)} clash with compose "
            f"service names ({', '.join(RESERVED)})"
        )
    defaults = variables(sc, tls)
    var = {k: f"${{{k}:-{v}}}" for k, v in defaults.items()}
    connect = var["ZFLEET_ROUTER"]

    doc: dict[str, Any] = {"version": FILE_FORMAT}
    if _is_builtin(source):
        scenario_arg, scenario_mount = sc.name, []
    else:
        scenario_arg = SCENARIO_FILE
        host = paths(scenario_file or Path(source))
        scenario_mount = [f"{host}:{SCENARIO_FILE}:ro"]

    zenoh_args: list[str] = []
    client_mounts: list[str] = []
    router_mounts: list[str] = []
    if tls:
        zenoh_args = ["--zenoh-config", ZENOH_CONFIG]
        router_mounts = [f"{paths(paths.docker / ROUTER_TLS_CONFIG)}:{ZENOH_CONFIG}:ro"]
        client_mounts = [f"{paths(paths.docker / CLIENT_TLS_CONFIG)}:{ZENOH_CONFIG}:ro"]

    scenario_args = ["--scenario", scenario_arg, "--fleet", var["FLEET"], "--seed", var["SEED"]]
    # No `init`: the zfleet process is PID 1 (it handles SIGTERM; the healthcheck reads it).
    base: dict[str, Any] = {"image": IMAGE, "networks": ["fleet"]}
    tls_volumes = [f"{paths(paths.docker / 'certs')}:{CERTS_DIR}:ro"] if tls else []

    def healthcheck(code: str, interval: str, retries: int, start: str) -> dict[str, Any]:
        return {
            "test": ["CMD", "python", "-c", code],
            "interval": interval,
            "timeout": "3s",
            "retries": retries,
            "start_period": start,
        }

    def router_healthy() -> dict[str, Any]:
        return {"router": {"condition": "service_healthy"}}

    def after_world() -> dict[str, Any]:
        return {**router_healthy(), "world": {"condition": "service_started"}}

    services: dict[str, Any] = {}
    services["router"] = {
        **base,
        # only the router is built: the other services use the image it tags
        "build": {"context": paths(paths.context), "dockerfile": "docker/Dockerfile"},
        "command": [
            "router",
            "--listen",
            f"{'tls' if tls else 'tcp'}/0.0.0.0:{ROUTER_PORT}",
            *zenoh_args,
        ],
        # ROUTER_PUBLISH=127.0.0.1: publishes on a free loopback port instead
        "ports": [f"{var['ROUTER_PUBLISH']}:{ROUTER_PORT}"],
        "healthcheck": healthcheck(ROUTER_HEALTH, "2s", 15, "2s"),
        "restart": "unless-stopped",
    }
    services["world"] = {
        **base,
        "command": [
            "world",
            *scenario_args,
            "--duration",
            var["DURATION"],
            "--out",
            f"{DATA_DIR}/{sc.name}",
            "--connect",
            connect,
            *zenoh_args,
        ],
        "depends_on": router_healthy(),
        "healthcheck": healthcheck(ALIVE_HEALTH, "5s", 3, "5s"),
        "restart": "on-failure:3",
        "stop_grace_period": "15s",
        "volumes": [f"runs:{DATA_DIR}"],
    }
    for v in sc.vehicles:
        services[v.id] = {
            **base,
            "command": ["agent", "--id", v.id, *scenario_args, "--connect", connect, *zenoh_args],
            "depends_on": after_world(),
            # `zfleet chaos kill` exits the agent itself (no launcher here holds its pid)
            "environment": {SELF_CRASH_ENV: "1"},
            "healthcheck": healthcheck(ALIVE_HEALTH, "5s", 3, "5s"),
            "restart": "on-failure:3",
        }
    services["observer"] = {
        **base,
        "command": [
            "observe",
            "--fleet",
            var["FLEET"],
            "--connect",
            connect,
            "--save",
            f"{DATA_DIR}/{sc.name}.rrd",
            *zenoh_args,
        ],
        "depends_on": after_world(),
        "healthcheck": healthcheck(ALIVE_HEALTH, "5s", 3, "5s"),
        "restart": "on-failure:3",
        "volumes": [f"runs:{DATA_DIR}"],
    }
    for name, svc in services.items():
        if name != "router":
            # never pull a registry image named zfleet: the router's build makes it
            svc["pull_policy"] = "never"
        if name == "router":
            mounts = router_mounts
        elif name == "observer":
            mounts = client_mounts
        else:
            mounts = scenario_mount + client_mounts
        if mounts or tls_volumes:
            svc["volumes"] = sorted(svc.get("volumes", []) + mounts + tls_volumes)
        svc["labels"] = {"org.zfleet.role": _role(sc, name), "org.zfleet.scenario": sc.name}

    doc["services"] = services
    doc["networks"] = {"fleet": {"driver": "bridge"}}
    doc["volumes"] = {"runs": {}}
    doc["x-zfleet"] = {
        "scenario": sc.name,
        "project": _project_name(sc.name),
        "variables": defaults,
        "generated-by": _command(source, tls),
    }
    return doc


def _role(sc: Scenario, service: str) -> str:
    for v in sc.vehicles:
        if v.id == service:
            return f"agent-{v.kind}-{v.role}"
    return service


def _command(source: str, tls: bool) -> str:
    return f"zfleet compose {source}" + (" --tls" if tls else "")


def lint(doc: dict[str, Any]) -> list[str]:
    """Checks docker compose makes at load time that the JSON schema cannot express.

    Every ``depends_on`` names a service, ``service_healthy`` targets have a healthcheck,
    networks / named volumes used are declared, every ``${VAR}`` has a default. Returns
    the problems found (empty when the file is fine).
    """
    problems: list[str] = []
    services = doc.get("services", {})
    for name, svc in sorted(services.items()):
        for dep, cond in sorted(svc.get("depends_on", {}).items()):
            if dep not in services:
                problems.append(f"{name}: depends_on unknown service {dep!r}")
            elif cond.get("condition") == "service_healthy" and "healthcheck" not in services[dep]:
                problems.append(f"{name}: waits for {dep} to be healthy, it has no healthcheck")
        for net in svc.get("networks", []):
            if net not in doc.get("networks", {}):
                problems.append(f"{name}: network {net!r} is not declared")
        for vol in svc.get("volumes", []):
            src = vol.split(":", 1)[0]
            if not src.startswith((".", "/")) and src not in doc.get("volumes", {}):
                problems.append(f"{name}: volume {src!r} is not declared")
    text = json.dumps(doc)
    for var in sorted(set(re.findall(r"(?<!\$)\$\{([^}]*)\}", text))):
        if ":-" not in var:
            problems.append(f"variable ${{{var}}} has no default")
    return problems


def render(doc: dict[str, Any]) -> str:
    """Deterministic text of a compose document: a comment header, then sorted JSON."""
    x = doc["x-zfleet"]
    header = (
        f"# Generated by `{x['generated-by']}`: do not edit by hand.\n"
        "# JSON is valid YAML; compose file format 2.4 runs with compose v1 and v2:\n"
        f"#   docker-compose -p {x['project']} -f <this file> up    "
        f"(v2: docker compose ...)\n"
    )
    return header + json.dumps(doc, indent=2, sort_keys=True, ensure_ascii=True) + "\n"


def render_env(doc: dict[str, Any]) -> str:
    """``.env`` text with the compose variables of ``doc`` and their defaults."""
    lines = [f"# compose variables of {doc['x-zfleet']['generated-by']!r} (defaults shown)"]
    lines += [f"{k}={v}" for k, v in sorted(doc["x-zfleet"]["variables"].items())]
    return "\n".join(lines) + "\n"


def generate(source: str, tls: bool = False, paths: Paths | None = None) -> str:
    """The compose file text for a scenario (what ``zfleet compose SOURCE`` prints)."""
    return render(build_compose(source, tls, paths))


def scenario_sidecar(output: Path) -> Path:
    """Where the resolved scenario of a TOML source goes: ``<output stem>.scenario.toml``."""
    return output.with_name(output.stem + ".scenario.toml")


def parse_text(text: str) -> dict[str, Any]:
    """Parse a file written by :func:`render` (comment lines, then JSON)."""
    body = "\n".join(line for line in text.splitlines() if not line.startswith("#"))
    return json.loads(body)


def cmd_compose(args: argparse.Namespace) -> int:
    """Write the compose file (stdout or ``-o``) and optionally the ``.env`` file."""
    out = Path(args.output) if args.output and args.output != "-" else None
    context = Path(args.context) if args.context else None
    sidecar = None if out is None or _is_builtin(args.scenario) else scenario_sidecar(out)
    try:
        paths = default_paths(out.parent if out else None, context)
        doc = build_compose(args.scenario, tls=args.tls, paths=paths, scenario_file=sidecar)
        resolved = to_toml(load(args.scenario)) if sidecar else ""
    except ScenarioError as exc:
        print(f"zfleet: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    text = render(doc)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        if sidecar is not None:
            sidecar.write_text(resolved)
            print(
                f"zfleet: wrote {sidecar} (the resolved scenario, mounted read-only)",
                file=sys.stderr,
            )
        out.write_text(text)
        print(f"zfleet: wrote {out} ({len(doc['services'])} services)", file=sys.stderr)
    else:
        sys.stdout.write(text)
    if args.env_file:
        env = Path(args.env_file)
        env.parent.mkdir(parents=True, exist_ok=True)
        env.write_text(render_env(doc))
        print(f"zfleet: wrote {env}", file=sys.stderr)
    return ExitCode.OK


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register the ``compose`` verb."""
    p = subparsers.add_parser(
        "compose",
        help="write a docker compose file for a scenario",
        description="Generate a docker compose file (JSON, valid YAML) with a Zenoh router, the "
        "world, one service per agent and an observer saving an .rrd file.",
    )
    p.add_argument("scenario", metavar="NAME|FILE", help="built-in name or TOML file")
    p.add_argument("-o", "--output", metavar="FILE", help="output file (default stdout)")
    p.add_argument(
        "--env-file",
        metavar="FILE",
        help="also write a .env file with FLEET, SEED and ZFLEET_ROUTER",
    )
    p.add_argument(
        "--tls",
        action="store_true",
        help="mutual TLS between router and clients (certs from make-certs.sh; default off)",
    )
    p.add_argument(
        "--context",
        metavar="REPO",
        help="repository root to build from, written as absolute paths (default: "
        "found from the working directory up, written relative to the "
        "output file's folder, or to the working directory for stdout)",
    )
    p.set_defaults(func=cmd_compose)
