"""The MAVLink log protocol over the vehicle's logs (``sitl_plant.onboard_files``: one
per arming, the truth log's rows of that flight), as PX4's ``MavlinkLogHandler`` runs
it:

- LOG_REQUEST_LIST: the list is made now (a log still growing is listed at its size
  now); one LOG_ENTRY per log from ``start`` to ``end`` (0xFFFF: the last), ids from 0,
  ``time_utc`` the log's start (UTC s), ``num_logs`` the count, ``last_log_num`` the
  ``end`` asked or, for 0xFFFF, ``num_logs`` (PX4's value). No logs: one LOG_ENTRY of
  zeros, as the MAVLink spec asks (PX4 v1.16 then sends nothing, and a client waits for
  its timeout);
- LOG_REQUEST_DATA: LOG_DATA of 90 bytes (the last one shorter) from ``ofs`` until
  ``ofs + count`` or the end, streamed a few per vehicle step; ignored before a list,
  for an id not in it or an offset at or past the end (PX4). A lost LOG_DATA is asked
  for again by the client with its offset: the service serves any range, any number
  of times;
- LOG_REQUEST_END stops a transfer; LOG_ERASE erases every log (the truth log's file
  stays: it is the run's record).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from sitl_plant.mavlink.protocol import COMPONENT_ID, WireEvent
from sitl_plant.mavlink.wire import Link, Wire
from sitl_plant.onboard_files import LogFile, OnboardFiles

DATA_BYTES = 90  # LOG_DATA.data
ALL = 0xFFFF  # LOG_REQUEST_LIST.end: up to the last log
PACKETS_PER_STEP = 64


@dataclass
class _Transfer:
    link: Link
    log_id: int
    content: bytes
    offset: int
    end: int  # exclusive


class LogService:
    """LOG_REQUEST_LIST / DATA / END and LOG_ERASE (``handlers``); ``after_step`` once
    per vehicle step streams the data asked for."""

    def __init__(self, files: OnboardFiles, wire: Wire) -> None:
        self._files = files
        self._wire = wire
        self._counters: Counter[str] = wire.counters
        self._listed: list[LogFile] | None = None  # None until a LOG_REQUEST_LIST
        self._cache: tuple[int, bytes] | None = None  # (log id, content) last read
        self._transfer: _Transfer | None = None
        self.handlers: dict[str, Callable[[Link, Any], None]] = {
            "LOG_REQUEST_LIST": self.on_log_request_list,
            "LOG_REQUEST_DATA": self.on_log_request_data,
            "LOG_REQUEST_END": self.on_log_request_end,
            "LOG_ERASE": self.on_log_erase,
        }

    def _for_us(self, msg: Any) -> bool:
        ok = msg.target_system == self._wire.system_id and msg.target_component in (
            0,
            COMPONENT_ID,
        )
        if not ok:
            self._counters[WireEvent.NOT_FOR_US] += 1
        return ok

    def on_log_request_list(self, link: Link, msg: Any) -> None:
        if not self._for_us(msg):
            return
        logs = self._files.logs()
        self._listed, self._cache = logs, None
        if not logs:
            self._wire.send(link, link.mav.log_entry_encode(0, 0, 0, 0, 0))
            return
        last = len(logs) if msg.end == ALL else msg.end
        for log_id in range(msg.start, min(msg.end, len(logs) - 1) + 1):
            log = logs[log_id]
            entry = link.mav.log_entry_encode(
                log_id, len(logs), last, log.time_utc_s, log.size_bytes
            )
            self._wire.send(link, entry)

    def on_log_request_data(self, link: Link, msg: Any) -> None:
        if not self._for_us(msg):
            return
        listed = self._listed
        if listed is None or msg.id >= len(listed) or msg.ofs >= listed[msg.id].size_bytes:
            self._transfer = None
            return
        content = self._content(msg.id, listed[msg.id])
        end = min(len(content), msg.ofs + msg.count)
        self._transfer = _Transfer(link, msg.id, content, msg.ofs, end)
        self._send_data()

    def on_log_request_end(self, link: Link, msg: Any) -> None:
        if self._for_us(msg):
            self._transfer = None

    def on_log_erase(self, link: Link, msg: Any) -> None:
        if self._for_us(msg):
            self._transfer, self._listed, self._cache = None, None, None
            self._files.erase_logs()

    def after_step(self) -> None:
        if self._transfer is not None:
            self._send_data()

    def _content(self, log_id: int, log: LogFile) -> bytes:
        if self._cache is None or self._cache[0] != log_id:
            self._cache = (log_id, self._files.log_bytes(log))
        return self._cache[1]

    def _send_data(self) -> None:
        t = self._transfer
        assert t is not None
        for _ in range(PACKETS_PER_STEP):
            chunk = t.content[t.offset : min(t.end, t.offset + DATA_BYTES)]
            data = list(chunk.ljust(DATA_BYTES, b"\x00"))
            self._wire.send(
                t.link, t.link.mav.log_data_encode(t.log_id, t.offset, len(chunk), data)
            )
            t.offset += len(chunk)
            if t.offset >= t.end:
                self._transfer = None
                return
