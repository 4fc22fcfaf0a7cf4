"""What the offboard process makes of an autopilot's parameters, as pure functions: the
thrust to send under ArduCopter's angle boost, whether its GCS failsafe lands the
vehicle when the offboard process dies, and whether a hover thrust it reports is one it
has learned. The process reads the parameters; nothing here does I/O
(``docs/ardupilot.md``).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from numpy.typing import NDArray

from offboard.setpoints import AttitudeSetpoint, RatesSetpoint, Setpoint

Array = NDArray[np.float64]

# ArduCopter's get_throttle_boosted: throttle / max(cos(target tilt), 0.1)
MIN_BOOST_COS = 0.1
# a hover thrust read twice this far apart (1 s of a level hover) is still being learned:
# ArduCopter's 10 s time constant moves it so much in a second when it is 0.002 (0.5 %)
# or more from the vehicle's
HOVER_PARAM_MOVING = 2e-4
HOVER_PARAM_DEFAULT_TOLERANCE = 5e-4


def vertical_cos(q_wxyz: Array) -> float:
    """Cosine of the tilt of a body-to-world rotation: the body's thrust axis against the
    vertical, the same in ENU/FLU and NED/FRD (both axes flip together)."""
    _, x, y, _ = (float(c) for c in q_wxyz)
    return 1.0 - 2.0 * (x * x + y * y)


def unboosted(setpoint: Setpoint, q_now_wxyz: Array) -> Setpoint:
    """The setpoint whose thrust, after ArduCopter's angle boost (the throttle divided by
    the cosine of the target tilt, at least 0.1), is the law's: the law's thrust already
    accounts for the tilt, boosted it would count it twice. The target tilt is the
    setpoint's attitude; with body rates only, ArduCopter's target is integrated from
    where the vehicle is, so its attitude now (``q_now_wxyz``, body to world)."""
    if isinstance(setpoint, AttitudeSetpoint):
        cos_tilt = vertical_cos(setpoint.q_ned_frd)
    elif isinstance(setpoint, RatesSetpoint):
        cos_tilt = vertical_cos(q_now_wxyz)
    else:
        return setpoint  # no thrust through GUIDED's attitude controller
    factor = min(1.0, max(MIN_BOOST_COS, cos_tilt))
    return dataclasses.replace(setpoint, thrust_norm=setpoint.thrust_norm * factor)


def gcs_failsafe_gap(
    enable: float | None,
    gcs_sysid: float | None,
    gcs_sysid_hi: float | None,
    own_sysid: int,
    sysid_param: str,
) -> str | None:
    """Why ArduCopter's GCS failsafe would not land the vehicle if the offboard process
    (MAVLink system ``own_sysid``) died in flight, None if it would. The failsafe
    (ArduCopter failsafe_gcs_check) acts ``FS_GCS_TIMEOUT`` after the last heartbeat
    from the ground station ids (``sysid_param``, up to ``MAV_GCS_SYSID_HI`` if that is
    not below it); any of them alive keeps it off. Without it, the vehicle flies the
    last setpoint for GUID_TIMEOUT, then holds its height, armed, indefinitely."""
    if enable is None:
        return "FS_GCS_ENABLE could not be read"
    if int(enable) == 0:
        return "FS_GCS_ENABLE is 0 (no GCS failsafe)"
    if gcs_sysid is None:
        return f"{sysid_param} could not be read"
    low, high = int(gcs_sysid), int(gcs_sysid_hi or 0)
    if high < low:
        high = low
    if not low <= own_sysid <= high:
        return (f"{sysid_param} is {low}: the failsafe watches system {low}"
                f"{'' if high == low else f'-{high}'}, not flmpc's {own_sysid}")  # fmt: skip
    if high > low:
        return (f"{sysid_param} {low} to MAV_GCS_SYSID_HI {high}: a ground station in that "
                f"range keeps the failsafe off after flmpc ({own_sysid}) dies")  # fmt: skip
    return None


def hover_param_doubt(
    name: str,
    learn: float | None,
    reads: list[float],
    defaults: tuple[float, ...],
) -> str | None:
    """Why a hover thrust parameter is not the vehicle's hover thrust yet, None if it
    can be taken. ArduCopter (``MOT_HOVER_LEARN`` 1 or 2) learns ``MOT_THST_HOVER`` with
    a 10 s time constant, and only in a level hover of its own: at its default (0.35 in
    the firmware, 0.39 in the SITL's parameters) it has not learned it; two reads a
    second apart that differ, it is still learning. Learning off (0): the user's value."""
    if (learn is not None and int(learn) == 0) or not reads:
        return None
    first, last = reads[0], reads[-1]
    if any(abs(first - d) < HOVER_PARAM_DEFAULT_TOLERANCE for d in defaults):
        return (f"{name} {first:.3f} is ArduCopter's default: not learned yet (it learns it "
                f"only in a level hover of its own)")  # fmt: skip
    if abs(last - first) > HOVER_PARAM_MOVING:
        return f"{name} still being learned ({first:.3f}, then {last:.3f} a second later)"
    return None
