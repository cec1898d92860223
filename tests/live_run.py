"""A ``zfleet run`` in the background for tests that join it while it runs: its output is
pumped, the router's endpoint parsed, and the launcher reaped (killed if it overruns)."""

from __future__ import annotations

import re
import subprocess
import threading
import time
from pathlib import Path
from types import TracebackType

from tests.conftest import ZFLEET


class LiveRun:
    """``with LiveRun(["formation", "--duration", "6"], out) as run: run.endpoint ...``"""

    def __init__(self, args: list[str], out: Path, scheme: str = "tcp") -> None:
        self.out = out
        self.lines: list[str] = []
        self._ep: list[str] = []
        self._scheme = scheme
        self.proc = subprocess.Popen(
            [*ZFLEET, "run", *args, "--no-report", "--out", str(out)],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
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
