"""Commands: COMMAND_LONG sent until its COMMAND_ACK (or the tries run out)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from offboard.link.messages import MAV_RESULT_IN_PROGRESS, CommandAck, Event
from offboard.link.transport import Transport


class CommandService(Transport):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._decoders["COMMAND_ACK"] = lambda msg: CommandAck(msg.command, msg.result)

    def send_command_long(
        self, command: int, params: tuple[float, ...], confirmation: int = 0
    ) -> bool:
        p = tuple(params) + (0.0,) * (7 - len(params))
        return self._send(self.mav.command_long_send, self.target_system,
                          self.target_component, command, confirmation, *p)  # fmt: skip

    def command_long(
        self,
        command: int,
        params: tuple[float, ...],
        *,
        timeout_s: float = 1.0,
        retries: int = 3,
        on_event: Callable[[Event], None] | None = None,
        while_waiting: Callable[[], None] | None = None,
    ) -> int | None:
        """Send a COMMAND_LONG and wait (wall ``timeout_s`` per try) for its ACK, re-sending
        with the confirmation counter raised; returns MAV_RESULT, or None after ``retries``
        unanswered tries. Other events go to ``on_event`` while waiting (keep a lockstep
        peer answered through it); ``while_waiting`` runs every 20 ms or sooner (keep a
        setpoint stream going)."""

        def send(attempt: int) -> None:
            self.send_command_long(command, params, confirmation=attempt)

        def answer(event: Event) -> tuple[bool, int | None]:
            if isinstance(event, CommandAck) and event.command == command:
                # IN_PROGRESS is ours but not the answer: the final ACK follows
                return True, None if event.result == MAV_RESULT_IN_PROGRESS else event.result
            return False, None

        return self._request(send, answer, timeout_s, retries, on_event, while_waiting)
