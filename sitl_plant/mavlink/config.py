"""Where and how the SITL talks (``SitlWireConfig``) and the telemetry it streams by
default on each link."""

from __future__ import annotations

from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as ml

from sitl_plant.lockstep import MAX_LOCKSTEP_SPIN_S
from sitl_plant.mavlink.protocol import Address


@dataclass(frozen=True)
class SitlWireConfig:
    """Where and how the SITL talks. Ports left None follow PX4 SITL for ``instance``:
    api remote ``14540 + N`` (local ``14580 + N``), gcs remote ``14550`` (local
    ``18570 + N``); system id ``N + 1``. A local port of 0 lets the OS choose."""

    host: str = "127.0.0.1"  # where the default peers are
    bind_host: str = "0.0.0.0"  # local address of both sockets (PX4 binds all)
    instance: int = 0
    api_port: int | None = None
    gcs_port: int | None = None
    api_local_port: int | None = None
    gcs_local_port: int | None = None
    gcs_enabled: bool = True
    lockstep: bool = False
    lockstep_period_s: float = 0.01  # vehicle advance per lockstep tick (s)
    lockstep_timeout_s: float = 2.0  # wall clock, once the peer has answered once
    # wait for the answer without sleeping this long (wall) first: a peer that answers
    # within it then costs no wake-up of a sleeping process (docs/lockstep.md)
    lockstep_spin_s: float = 0.0
    lockstep_resend_s: float = 0.5  # wall clock: re-send while waiting
    speed_factor: float = 1.0  # real time: simulated seconds per wall second
    realtime_step_s: float = 0.004  # real time: vehicle advance per step (s)
    max_catch_up_s: float = 0.25  # real time: farther behind than this, the clock resets
    params_per_pass: int = 20  # PARAM_VALUE burst per loop pass and link (PX4 paces too)
    gcs_quiet_in_lockstep: bool = True  # lockstep: gcs link sends HEARTBEAT only till heard
    # MAVLink 2 signing: the 32-byte secret (None: no signing; never in repr) and where
    # the signing timestamps start at the earliest (10 us since 2015; the wall clock if
    # later), so that a restart never reuses one (``docs/signing.md``)
    signing_key: bytes | None = field(default=None, repr=False)
    signing_initial_timestamp: int = 0

    def __post_init__(self) -> None:
        if self.signing_key is not None and (
            not isinstance(self.signing_key, bytes) or len(self.signing_key) != 32
        ):
            raise ValueError("signing_key must be 32 bytes")  # its content stays out
        if not 0 <= self.signing_initial_timestamp < 1 << 48:
            raise ValueError(
                f"signing_initial_timestamp must be in [0, 2^48), got {self.signing_initial_timestamp!r}"
            )
        if not 0 <= self.instance <= 250:
            raise ValueError(f"instance must be in [0, 250], got {self.instance}")
        for name in ("api_port", "gcs_port", "api_local_port", "gcs_local_port"):
            port = getattr(self, name)
            if port is not None and not 0 <= port <= 65535:
                raise ValueError(f"{name} must be a UDP port, got {port}")
        period_us = self.lockstep_period_s * 1e6
        if not (period_us >= 1000 and abs(period_us - round(period_us / 1000) * 1000) < 1e-6):
            raise ValueError(
                f"lockstep_period_s must be a positive multiple of 1 ms (time_boot_ms "
                f"resolution), got {self.lockstep_period_s!r}"
            )
        if not self.lockstep_timeout_s > 0 or not self.lockstep_resend_s > 0:
            raise ValueError("lockstep_timeout_s and lockstep_resend_s must be > 0")
        if not 0.0 <= self.lockstep_spin_s <= MAX_LOCKSTEP_SPIN_S:
            raise ValueError(
                f"lockstep_spin_s must be 0 to {MAX_LOCKSTEP_SPIN_S:g} s, got {self.lockstep_spin_s!r}"
            )
        if not self.speed_factor > 0:
            raise ValueError(f"speed_factor must be > 0, got {self.speed_factor!r}")
        if not 1e-4 <= self.realtime_step_s <= 0.1:
            raise ValueError(
                f"realtime_step_s must be in [1e-4, 0.1] s, got {self.realtime_step_s!r}"
            )

    @property
    def system_id(self) -> int:
        return self.instance + 1

    @property
    def api_remote(self) -> Address:
        return (self.host, self.api_port if self.api_port is not None else 14540 + self.instance)

    @property
    def gcs_remote(self) -> Address:
        return (self.host, self.gcs_port if self.gcs_port is not None else 14550)

    @property
    def api_local(self) -> Address:
        port = self.api_local_port if self.api_local_port is not None else 14580 + self.instance
        return (self.bind_host, port)

    @property
    def gcs_local(self) -> Address:
        port = self.gcs_local_port if self.gcs_local_port is not None else 18570 + self.instance
        return (self.bind_host, port)


# Default stream rates (Hz, simulated time) per link: the PX4 configuration the
# reference capture measured (idle_stream.*.messages_per_s, rounded to PX4's configured
# rate; e.g. ATTITUDE measured 94.9 on 14540 for 100 configured). GLOBAL_POSITION_INT
# measured 42 (PX4's global position topic updates slower); ours is always fresh: 50.
API_RATES_HZ: dict[int, float] = {
    ml.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    ml.MAVLINK_MSG_ID_ATTITUDE: 100.0,
    ml.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    ml.MAVLINK_MSG_ID_ODOMETRY: 30.0,
    ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    ml.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
    ml.MAVLINK_MSG_ID_HIGHRES_IMU: 50.0,
    ml.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    ml.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    ml.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    ml.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    ml.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 10.0,
    ml.MAVLINK_MSG_ID_ATTITUDE_TARGET: 10.0,
    ml.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 10.0,
    ml.MAVLINK_MSG_ID_VFR_HUD: 10.0,
    ml.MAVLINK_MSG_ID_ALTITUDE: 10.0,
    ml.MAVLINK_MSG_ID_TIMESYNC: 10.0,
    ml.MAVLINK_MSG_ID_GPS_RAW_INT: 8.0,  # measured 7.8
    ml.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    ml.MAVLINK_MSG_ID_PING: 1.0,
    ml.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    ml.MAVLINK_MSG_ID_SCALED_PRESSURE: 1.0,
    ml.MAVLINK_MSG_ID_VIBRATION: 0.5,
}
GCS_RATES_HZ: dict[int, float] = {
    ml.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    ml.MAVLINK_MSG_ID_ATTITUDE: 50.0,
    ml.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    ml.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 50.0,
    ml.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
    ml.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    ml.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    ml.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    ml.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    ml.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 50.0,
    ml.MAVLINK_MSG_ID_ATTITUDE_TARGET: 50.0,
    ml.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 50.0,
    ml.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    ml.MAVLINK_MSG_ID_ALTITUDE: 1.0,
    ml.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    ml.MAVLINK_MSG_ID_PING: 0.1,
    ml.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    ml.MAVLINK_MSG_ID_SCALED_PRESSURE: 1.0,
    ml.MAVLINK_MSG_ID_VIBRATION: 0.1,
}


def interval_us(rate_hz: float) -> int:
    return max(1, round(1e6 / rate_hz))
