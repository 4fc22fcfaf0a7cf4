"""How an offboard mission ends: the process's exit codes, and the exception a stage
raises to end the mission with one of them and one line for the user."""

from __future__ import annotations

import enum


class ExitCode(enum.IntEnum):
    OK = 0
    BAD_INPUT = 2
    NO_VEHICLE = 3  # no heartbeat / no valid position in time
    ARM_DENIED = 4
    OFFBOARD_REJECTED = 5
    FLIGHT_FAILED = 6  # takeoff not completed, landing not confirmed
    LINK_LOST = 7  # telemetry stale in flight: commanding stopped, the vehicle's failsafe flew
    VEHICLE_SETUP = 8  # a vehicle parameter must change first (ArduPilot's GUID_OPTIONS)
    INTERRUPTED = 130


class MissionAbort(Exception):
    def __init__(self, code: ExitCode, message: str) -> None:
        super().__init__(message)
        self.code = code
