"""Streams: message intervals (SET_MESSAGE_INTERVAL), the state stream chosen and read
alone, and the streams nothing here reads turned off."""

from __future__ import annotations

from typing import Any

from offboard.link.commands import CommandService
from offboard.link.messages import MAV_RESULT_ACCEPTED, ml

# SET_MESSAGE_INTERVAL's "disable this stream" (PX4 and ArduPilot).
STREAM_OFF_US = -1
# Streams PX4 sends on an onboard link by default that the offboard process never reads.
UNUSED_STREAMS = (
    ml.MAVLINK_MSG_ID_HIGHRES_IMU, ml.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
    ml.MAVLINK_MSG_ID_ATTITUDE_TARGET, ml.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    ml.MAVLINK_MSG_ID_VFR_HUD, ml.MAVLINK_MSG_ID_ALTITUDE, ml.MAVLINK_MSG_ID_GPS_RAW_INT,
    ml.MAVLINK_MSG_ID_SYSTEM_TIME, ml.MAVLINK_MSG_ID_MISSION_CURRENT,
    ml.MAVLINK_MSG_ID_SCALED_PRESSURE, ml.MAVLINK_MSG_ID_VIBRATION,
    ml.MAVLINK_MSG_ID_ESTIMATOR_STATUS, ml.MAVLINK_MSG_ID_DISTANCE_SENSOR,
)  # fmt: skip
# What carries the state without ODOMETRY: attitude (either form) and local position.
STATE_PAIR_STREAMS = (
    ml.MAVLINK_MSG_ID_ATTITUDE, ml.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
)  # fmt: skip
# request_telemetry's answers and their streams (the attitude one first)
TELEMETRY_STREAMS = {
    "odometry": (ml.MAVLINK_MSG_ID_ODOMETRY,),
    "local_position+attitude_quaternion": STATE_PAIR_STREAMS[1:],
    "local_position+attitude": (ml.MAVLINK_MSG_ID_ATTITUDE, ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
}


class StreamService(CommandService):
    def request_message_interval(self, msg_id: int, rate_hz: float, **kwargs: Any) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL at ``rate_hz`` (0: off); True if accepted."""
        interval_us = round(1e6 / rate_hz) if rate_hz > 0 else STREAM_OFF_US
        result = self.command_long(ml.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, interval_us), **kwargs)
        return result == MAV_RESULT_ACCEPTED

    def silence_unused_streams(self, telemetry: str, **kwargs: Any) -> list[str]:
        """Turn off the vehicle's streams on this link that nothing here reads
        (``UNUSED_STREAMS``, and the attitude/position pair when ODOMETRY carries the
        state); returns the names of those the vehicle turned off. Every stream left
        costs a decode per message on the companion computer and, in lockstep, on the
        vehicle's side of each round trip."""
        unused = UNUSED_STREAMS + (STATE_PAIR_STREAMS if telemetry == "odometry" else ())
        # read once, at takeoff (the home altitude): 1 Hz is plenty
        self.request_message_interval(ml.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 1.0, **kwargs)
        return [ml.mavlink_map[msg_id].msgname for msg_id in unused
                if self.request_message_interval(msg_id, 0.0, **kwargs)]  # fmt: skip

    def set_state_rate(self, telemetry: str, rate_hz: float, **kwargs: Any) -> bool:
        """The rate of the stream(s) that carry the state (``request_telemetry``'s answer)."""
        ids = TELEMETRY_STREAMS.get(telemetry, ())
        return all([self.request_message_interval(msg_id, rate_hz, **kwargs) for msg_id in ids])

    def request_telemetry(self, rate_hz: float, *, odometry: bool = True, **kwargs: Any) -> str:
        """ODOMETRY at ``rate_hz`` (unless ``odometry`` is off), else LOCAL_POSITION_NED
        with ATTITUDE_QUATERNION, or ATTITUDE if that is refused; returns which (a key of
        ``TELEMETRY_STREAMS``, or "none")."""
        chosen = "none"
        if odometry and self.request_message_interval(
            ml.MAVLINK_MSG_ID_ODOMETRY, rate_hz, **kwargs
        ):
            chosen = "odometry"
        else:
            ok_pos = self.request_message_interval(
                ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED, rate_hz, **kwargs
            )
            for telemetry in ("local_position+attitude_quaternion", "local_position+attitude"):
                if self.request_message_interval(
                    TELEMETRY_STREAMS[telemetry][0], rate_hz, **kwargs
                ):
                    chosen = telemetry if ok_pos else "none"
                    break
        if chosen != "none":
            # one source of the state: a second one (PX4 streams LOCAL_POSITION_NED beside
            # ODOMETRY) would be read as thousands of duplicate samples a flight
            self.state_messages = frozenset(
                ml.mavlink_map[msg_id].msgname for msg_id in TELEMETRY_STREAMS[chosen]
            )
        return chosen
