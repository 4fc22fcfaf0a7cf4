"""Parameters: PARAM_REQUEST_READ and PARAM_SET, each sent until its PARAM_VALUE."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from offboard.link.messages import Event, ParamValue
from offboard.link.transport import Transport


class ParameterService(Transport):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._decoders["PARAM_VALUE"] = _param_value

    def _await_param(
        self,
        send: Callable[[], bool],
        name: str,
        *,
        timeout_s: float = 1.0,
        retries: int = 3,
        on_event: Callable[[Event], None] | None = None,
        while_waiting: Callable[[], None] | None = None,
    ) -> float | None:
        """``send`` (a request naming ``name``) until its PARAM_VALUE arrives, as
        :meth:`command_long` waits for an ACK; the value, or None after ``retries``."""

        def answer(event: Event) -> tuple[bool, float | None]:
            if isinstance(event, ParamValue) and event.name == name:
                return True, event.value
            return False, None

        return self._request(
            lambda attempt: send(), answer, timeout_s, retries, on_event, while_waiting
        )

    def read_param(self, name: str, **kwargs: Any) -> float | None:
        """PARAM_REQUEST_READ of ``name`` (at most 16 characters); its value, or None."""

        def send() -> bool:
            return self._send(self.mav.param_request_read_send, self.target_system,
                              self.target_component, name.encode("ascii"), -1)  # fmt: skip

        return self._await_param(send, name, **kwargs)

    def set_param(self, name: str, value: float, param_type: int, **kwargs: Any) -> float | None:
        """PARAM_SET; the value the vehicle answers with (what it now holds), or None."""

        def send() -> bool:
            return self._send(self.mav.param_set_send, self.target_system, self.target_component,
                              name.encode("ascii"), float(value), param_type)  # fmt: skip

        return self._await_param(send, name, **kwargs)


def _param_value(msg: Any) -> ParamValue:
    name = (
        msg.param_id.decode("ascii", "replace")
        if isinstance(msg.param_id, bytes)
        else str(msg.param_id)
    )
    return ParamValue(name.rstrip("\x00"), float(msg.param_value), int(msg.param_type))
