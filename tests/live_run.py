"""A ``zfleet run`` in the background for tests that join it while it runs: its output is
pumped, the router's endpoint parsed, and the launcher reaped (killed if it overruns)."""

from __future__ import annotations

import os
import re
import subprocess
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from types import TracebackType

from tests.conftest import ZFLEET, assert_no_orphans


class LiveRun:
    """``with LiveRun(["formation", "--duration", "6"], out) as run: run.endpoint ...``"""

    def __init__(
        self,
        args: list[str],
        out: Path,
        scheme: str = "tcp",
        env: dict[str, str] | None = None,
    ) -> None:
        self.out = out
        self.lines: list[str] = []
        self._ep: list[str] = []
        self._scheme = scheme
        self.proc = subprocess.Popen(
            [*ZFLEET, "run", *args, "--no-report", "--out", str(out)],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
        )
        self._reader = threading.Thread(target=self._pump, daemon=True)
        self._reader.start()

    def _pump(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(f"{time.monotonic():.3f} {line}")
            m = re.search(rf"router listening on ({self._scheme}/\S+?)[ ,]", line)
            if m and not self._ep:
                self._ep.append(m.group(1))

    @property
    def text(self) -> str:
        return "".join(self.lines)

    def endpoint(self, timeout: float = 30.0) -> str:
        end = time.monotonic() + timeout
        while not self._ep and time.monotonic() < end and self.proc.poll() is None:
            time.sleep(0.05)
        assert self._ep, self.text[-3000:]
        return self._ep[0]

    def running(self, timeout: float = 120.0) -> str:
        """Wait until the world's loop runs (its first real-time-factor line); the router's
        endpoint. Fails, with the launcher's output, if the run ended or did not get there."""
        end = time.monotonic() + timeout
        while (
            time.monotonic() < end
            and self.proc.poll() is None
            and not any("rtf" in x for x in self.lines)
        ):
            time.sleep(0.2)
        assert self.proc.poll() is None and any("rtf" in x for x in self.lines), self.text[-3000:]
        return self.endpoint()

    def wait(self, timeout: float) -> int:
        return self.proc.wait(timeout=timeout)

    def __enter__(self) -> LiveRun:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self._reader.join(timeout=5)
        if self.out.is_dir():  # the whole output, for a failure's post-mortem
            (self.out / "launcher.log").write_text(self.text)


POINT = ["--set", "models.uav=point", "--set", "models.auv=point"]


@contextmanager
def registered_fleet(tmp: Path, extra: Sequence[str] = ()) -> Iterator[tuple[dict[str, str], Path]]:
    """A 60 s realtime formation fleet (point models, baseline law, dt 0.02) registered in a
    private registry under ``tmp``, running once it prints its first rtf line: (env for the
    tools, run folder). Terminated, reaped and checked for orphans on exit."""
    env = dict(os.environ, ZFLEET_RUNTIME_DIR=str(tmp / "registry"), PYTHONUNBUFFERED="1")
    out = tmp / "run"
    args = ["formation", "--mode", "realtime", "--duration", "60", "--set", "clock.dt=0.02"]
    with LiveRun([*args, "--controller", "baseline", *extra, *POINT], out, env=env) as run:
        try:
            run.running()
            yield env, out
        finally:
            run.proc.terminate()
            try:
                run.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                run.proc.kill()
                run.proc.wait()
            assert_no_orphans(out)
