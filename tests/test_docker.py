"""System test: the containment demo in containers on a real Docker engine.

Builds the image with docker/build-image.sh (the debootstrap base where Docker Hub cannot be
reached), brings up docker/compose.containment.yml with the compose that is installed (v1
docker-compose or v2 docker compose), reads metrics.json and trajectories.npz from the runs
volume, and takes everything down, asserting that no container, network or volume of the
project is left. Then the same demo split over two compose projects joined by a user network
and ZFLEET_ROUTER must give the same trajectories bit for bit (lock-step), and a run with
`zfleet chaos kill` on one agent and `docker stop` / `start` of another shows both outages as
uncontrolled ticks. A Docker daemon is started (and stopped again, by pid) when none runs; the
module skips, saying why, only where no daemon can run.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from zfleet.launch.compose import build_compose

pytestmark = [pytest.mark.docker, pytest.mark.system, pytest.mark.serial]

ROOT = Path(__file__).resolve().parent.parent
COMPOSE_FILE = ROOT / "docker" / "compose.containment.yml"
SCENARIO = "containment-obstacles"
IMAGE = "zfleet:latest"
DURATION = 8.0  # sim s of each demo run (the scenario's 60 s, shortened through DURATION)
CHAOS_DURATION = 45.0
DT = 0.01
AGENTS = sorted(
    n for n in build_compose(SCENARIO)["services"] if n not in ("router", "world", "observer")
)


def _run(
    cmd: list[str], timeout: float = 120, check: bool = True, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess:
    r = subprocess.run(
        cmd, capture_output=True, text=True, timeout=timeout, env={**os.environ, **(env or {})}
    )
    if check and r.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} exited {r.returncode}:\n{r.stdout}\n{r.stderr}")
    return r


def _engine_up() -> bool:
    if shutil.which("docker") is None:
        return False
    return subprocess.run(["docker", "info"], capture_output=True, timeout=30).returncode == 0


@pytest.fixture(scope="module")
def engine(tmp_path_factory) -> Iterator[None]:
    """A running Docker daemon: the one there is, else one this fixture starts and stops."""
    proc = None
    if not _engine_up():
        why = None
        if shutil.which("docker") is None or shutil.which("dockerd") is None:
            why = "docker / dockerd not installed (make sysdeps installs docker.io as root)"
        elif os.geteuid() != 0:
            why = "no Docker daemon runs and starting one needs root"
        if why is None:
            log = tmp_path_factory.mktemp("dockerd") / "dockerd.log"
            with open(log, "w") as f:
                proc = subprocess.Popen(
                    ["dockerd"], stdout=f, stderr=subprocess.STDOUT, start_new_session=True
                )
            end = time.monotonic() + 60
            while time.monotonic() < end and proc.poll() is None and not _engine_up():
                time.sleep(0.5)
            if not _engine_up():
                tail = log.read_text()[-1500:]
                if proc.poll() is None:
                    proc.terminate()
                    proc.wait(30)
                why = f"dockerd could not start here:\n{tail}"
        if why is not None:
            print(f"test_docker: skipped: {why}", file=sys.stderr)
            pytest.skip(why)
    yield
    if proc is not None:  # the daemon this fixture started, by its pid
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


@pytest.fixture(scope="module")
def compose(engine) -> list[str]:
    """The compose CLI: v2 (docker compose) when it is there, else v1 (docker-compose)."""
    if _run(["docker", "compose", "version"], check=False).returncode == 0:
        return ["docker", "compose"]
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    pytest.skip("neither docker compose (v2) nor docker-compose (v1) is installed")


@pytest.fixture(scope="module")
def image(engine) -> str:
    """zfleet:latest, built by docker/build-image.sh (layer cache makes a rebuild quick)."""
    t0 = time.monotonic()
    r = _run(["sh", str(ROOT / "docker" / "build-image.sh"), IMAGE], timeout=1500)
    print(f"{r.stdout}test_docker: image ready in {time.monotonic() - t0:.0f} s", file=sys.stderr)
    return IMAGE


class Project:
    """One compose project of the demo file, torn down (with its volumes) by :meth:`down`."""

    def __init__(
        self, compose: list[str], name: str, files: list[Path], env: dict[str, str]
    ) -> None:
        self.compose, self.name = compose, name
        self.args = [*compose, "-p", name, *(a for f in files for a in ("-f", str(f)))]
        self.env = {"ROUTER_PUBLISH": "127.0.0.1:", **env}

    def __call__(
        self, *args: str, timeout: float = 300, check: bool = True
    ) -> subprocess.CompletedProcess:
        return _run([*self.args, *args], timeout=timeout, check=check, env=self.env)

    def container(self, service: str) -> str:
        cid = self("ps", "-a", "-q", service).stdout.strip()
        assert cid, f"{self.name}: no container for {service}"
        return cid

    def wait_world(self, timeout: float) -> int:
        """Block until the world container exits; its exit code."""
        return int(
            _run(["docker", "wait", self.container("world")], timeout=timeout).stdout.strip()
        )

    def wait_log(self, service: str, text: str, timeout: float) -> None:
        """Poll the service's log until ``text`` appears."""
        cid = self.container(service)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            r = _run(["docker", "logs", cid], check=False)
            if text in r.stdout + r.stderr:
                return
            time.sleep(1.0)
        raise AssertionError(
            f"{self.name}: {text!r} not in the {service} log within {timeout:g} s\n{_logs(self)}"
        )

    def down(self) -> None:
        self("down", "-v", "--remove-orphans", "-t", "10", check=False)

    def leftovers(self) -> dict[str, list[str]]:
        """Containers, networks and volumes still labelled with this project."""
        label = f"label=com.docker.compose.project={self.name}"
        return {
            kind: _run(
                ["docker", kind, "ls", "-q", "--filter", label]
                if kind != "container"
                else ["docker", "ps", "-aq", "--filter", label]
            ).stdout.split()
            for kind in ("container", "network", "volume")
        }


def _copy_runs(project: Project, dest: Path) -> Path:
    """The runs volume's content, copied out through a throw-away container."""
    dest.mkdir(parents=True, exist_ok=True)
    _run(
        [
            "docker",
            "run",
            "--rm",
            "--user",
            "0",
            "--entrypoint",
            "cp",
            "-v",
            f"{project.name}_runs:/data:ro",
            "-v",
            f"{dest}:/out",
            IMAGE,
            "-r",
            "/data/.",
            "/out/",
        ]
    )
    return dest


def _logs(project: Project) -> str:
    return project("logs", "--no-color", "--tail", "30", check=False).stdout[-6000:]


def _check_metrics(metrics: dict, duration: float) -> None:
    ticks = int(round(duration / DT))
    assert metrics["complete"] is True and metrics["ticks"] == ticks, metrics
    assert metrics["collisions"] == 0
    assert metrics["containment_error_max_m"] is not None
    assert np.isfinite(metrics["containment_error_max_m"])
    assert metrics["decode_errors"] == 0


@pytest.fixture(scope="module")
def single_run(compose, image, tmp_path_factory) -> dict:
    """The demo as one compose project: metrics, trajectories, the up/down transcript."""
    out = tmp_path_factory.mktemp("single")
    p = Project(compose, f"zfleet-t{os.getpid()}", [COMPOSE_FILE], {"DURATION": f"{DURATION:g}"})
    t0 = time.monotonic()
    try:
        up = p("up", "-d")
        code = p.wait_world(timeout=600)
        wall = time.monotonic() - t0
        logs = _logs(p)
        assert code == 0, f"world exited {code}\n{logs}"
        runs = _copy_runs(p, out / "runs")
    finally:
        p.down()
    left = p.leftovers()
    metrics = json.loads((runs / SCENARIO / "metrics.json").read_text())
    print(
        f"test_docker: single project up -> world done in {wall:.1f} s; metrics: ticks "
        f"{metrics['ticks']}, containment_error_max_m {metrics['containment_error_max_m']}, "
        f"collisions {metrics['collisions']}, late {metrics['late_commands']}, world loop "
        f"{metrics['wall_time_s']:.1f} s wall (realtime factor "
        f"{metrics['realtime_factor']:.2f})",
        file=sys.stderr,
    )
    return {
        "metrics": metrics,
        "npz": dict(np.load(runs / SCENARIO / "trajectories.npz")),
        "runs": runs,
        "left": left,
        "up": up.stdout + up.stderr,
        "logs": logs,
    }


@pytest.mark.timeout(1800)
def test_containment_demo_runs_in_containers(single_run):
    _check_metrics(single_run["metrics"], DURATION)
    # the observer saved the run in the same volume
    rrd = single_run["runs"] / f"{SCENARIO}.rrd"
    assert rrd.is_file() and rrd.stat().st_size > 1000
    pos = single_run["npz"]["position"]
    assert pos.shape == (int(round(DURATION / DT)) + 1, len(AGENTS), 3)  # with the start
    assert all(v == [] for v in single_run["left"].values()), single_run["left"]


@pytest.mark.timeout(1800)
def test_split_projects_match_single_project_bit_for_bit(compose, image, single_run, tmp_path):
    """router + world + observer in one project, the agents in another, on one user network."""
    tag = f"{os.getpid()}"
    net = f"zfleet-split-{tag}"
    override = tmp_path / "shared-network.yml"
    # both projects attach their `fleet` network to the one created here
    override.write_text(
        json.dumps({"version": "2.4", "networks": {"fleet": {"external": True, "name": net}}})
    )
    files = [COMPOSE_FILE, override]
    core = Project(compose, f"zfleet-core{tag}", files, {"DURATION": f"{DURATION:g}"})
    agents = None
    _run(["docker", "network", "create", net])
    try:
        core("up", "-d", "router", "world", "observer")
        # the agents reach the router by its container name on the shared network
        router = (
            _run(["docker", "inspect", "-f", "{{.Name}}", core.container("router")])
            .stdout.strip()
            .lstrip("/")
        )
        agents = Project(
            compose,
            f"zfleet-agents{tag}",
            files,
            {"DURATION": f"{DURATION:g}", "ZFLEET_ROUTER": f"tcp/{router}:7447"},
        )
        agents("up", "-d", "--no-deps", *AGENTS)
        code = core.wait_world(timeout=600)
        assert code == 0, f"world exited {code}\n{_logs(core)}\n{_logs(agents)}"
        runs = _copy_runs(core, tmp_path / "runs")
    finally:
        if agents is not None:
            agents.down()
        core.down()
        _run(["docker", "network", "rm", net], check=False)
    metrics = json.loads((runs / SCENARIO / "metrics.json").read_text())
    _check_metrics(metrics, DURATION)
    split = np.load(runs / SCENARIO / "trajectories.npz")
    single = single_run["npz"]
    for key in ("t", "position", "velocity", "euler", "containment_error"):
        assert np.array_equal(split[key], single[key]), key
    for p in (core, agents):
        assert all(v == [] for v in p.leftovers().values()), p.leftovers()
    assert _run(["docker", "network", "ls", "-q", "--filter", f"name=^{net}$"]).stdout == ""
    print(
        f"test_docker: split run == single run bit for bit over {len(split['t'])} ticks; "
        f"containment_error_max_m {metrics['containment_error_max_m']}",
        file=sys.stderr,
    )


@pytest.mark.timeout(1800)
def test_chaos_kill_and_container_stop_show_downtime(compose, image, tmp_path):
    """`docker stop` / `docker start` one agent and `zfleet chaos kill` another (its restart
    policy brings it back) mid-run: the world's metrics count the ticks each was away."""
    killed, stopped = "auv2", "auv4"
    p = Project(
        compose, f"zfleet-chaos{os.getpid()}", [COMPOSE_FILE], {"DURATION": f"{CHAOS_DURATION:g}"}
    )
    try:
        p("up", "-d")
        port = p("port", "router", "7447").stdout.strip().rsplit(":", 1)[1]
        ep = f"tcp/127.0.0.1:{port}"
        p.wait_log("world", "agents up;", timeout=600)  # the clock runs from here on
        # both outages start at once, early in the run, whatever the machine's speed: the
        # chaos verb (a Python process) in the background, docker's own CLI for the stop;
        # while auv4 is away the others wait out neighbour_timeout for its share on every
        # tick, so the clock crawls: stay away long enough for some ticks to pass
        cid = p.container(stopped)
        chaos = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "zfleet.launch.cli",
                "chaos",
                "kill",
                killed,
                "--connect",
                ep,
                "--wait",
                "60",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        try:
            _run(["docker", "stop", "-t", "5", cid])
            time.sleep(6.0)
            _run(["docker", "start", cid])
            out, _ = chaos.communicate(timeout=120)
        finally:
            if chaos.poll() is None:
                chaos.kill()
                chaos.wait(10)
        assert chaos.returncode == 0, out
        r = subprocess.CompletedProcess(chaos.args, 0, out, "")
        assert "crash" in r.stdout, r.stdout
        victim = p.container(killed)
        end = time.monotonic() + 120
        while (
            time.monotonic() < end
            and int(_run(["docker", "inspect", "-f", "{{.RestartCount}}", victim]).stdout) < 1
        ):
            time.sleep(0.5)
        restarts = int(_run(["docker", "inspect", "-f", "{{.RestartCount}}", victim]).stdout)
        assert restarts == 1, f"{killed} was not restarted\n{_logs(p)}"
        code = p.wait_world(timeout=900)
        # the docker stop is a loss no fault announced: the run says so (complete: false,
        # exit 1); the announced chaos kill is not blamed
        assert code == 1, f"world exited {code}\n{_logs(p)}"
        # both came back and ended with the run (an agent exits 0 on the world's "done")
        back = {
            a: int(_run(["docker", "wait", p.container(a)], timeout=120).stdout)
            for a in (killed, stopped)
        }
        runs = _copy_runs(p, tmp_path / "runs")
        logs = p("logs", "--no-color", killed, check=False).stdout
    finally:
        p.down()
    metrics = json.loads((runs / SCENARIO / "metrics.json").read_text())
    assert metrics["complete"] is False
    assert metrics["failure"].startswith("agents lost without a fault: " + stopped), metrics
    assert killed not in metrics["failure"], metrics["failure"]
    assert metrics["ticks"] == int(round(CHAOS_DURATION / DT))
    down = {a: metrics["per_agent"][a]["uncontrolled_ticks"] for a in AGENTS}
    assert down[killed] > 0 and down[stopped] > 0, down
    assert all(n == 0 for a, n in down.items() if a not in (killed, stopped)), down
    assert back == {killed: 0, stopped: 0}, back
    assert metrics["faults"]["uncontrolled_ticks"] == down[killed] + down[stopped]
    assert "chaos kill" in logs, logs[-2000:]
    assert all(v == [] for v in p.leftovers().values()), p.leftovers()
    print(
        f"test_docker: downtime (uncontrolled ticks of {DT} s): {killed} {down[killed]} "
        f"(chaos kill, restart policy), {stopped} {down[stopped]} (docker stop/start); "
        f"collisions {metrics['collisions']}",
        file=sys.stderr,
    )
