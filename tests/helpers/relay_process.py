"""``flmpc relay`` in its own process, as a user runs it, for real-time flights: a relay
thread in the test's interpreter shares the GIL with the offboard loop, and starved beside
other workers it delivered seconds-old states (CI: exit 6 one step after the switch)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from types import TracebackType
from typing import Any


class RelayProcess:
    """``python -m mission.relay`` between ``listen`` and ``target`` (loopback ports) with
    ``flags``; ``outage()`` sends SIGUSR1 (the relay was started with
    ``--outage-on-signal outage_s``); ``stop()`` ends it and returns its JSON stats."""

    def __init__(
        self,
        listen_port: int,
        target_port: int,
        *,
        mode: str = "target-first",
        seed: int = 1,
        outage_s: float | None = None,
        flags: tuple[str, ...] = (),
    ) -> None:
        outage = ("--outage-on-signal", str(outage_s)) if outage_s is not None else ()
        self.process = subprocess.Popen(
            [sys.executable, "-m", "mission.relay", "--listen", f"127.0.0.1:{listen_port}",
             "--target", f"127.0.0.1:{target_port}", "--mode", mode, "--seed", str(seed),
             "--json", *outage, *flags],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )  # fmt: skip
        assert self.process.stderr is not None
        banner = self.process.stderr.readline()  # printed once both sockets are bound
        if not banner.startswith("relay: "):
            self.process.kill()
            raise RuntimeError(f"the relay did not start: {banner}{self.process.stderr.read()}")
        self.stats: dict[str, Any] | None = None
        self.stderr = ""

    def outage(self) -> None:
        self.process.send_signal(signal.SIGUSR1)

    def stop(self) -> dict[str, Any]:
        if self.stats is None:
            self.process.send_signal(signal.SIGINT)
            out, err = self.process.communicate(timeout=10)
            self.stderr = err
            self.stats = json.loads(out) if out.strip() else {}
        return self.stats

    def __enter__(self) -> RelayProcess:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()
