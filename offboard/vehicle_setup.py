"""The vehicle's set-up, read before it flies: the parameters an autopilot profile names
(the thrust option, the angle boost, the GCS failsafe that lands it if this process dies,
the hover thrust), checked, set where asked, and said in one line each. What they show
is kept in :class:`SetupFindings` for the flight and its summary."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from offboard.autopilot import AutopilotProfile
from offboard.hover_thrust import HoverThrustParams, plausible_hover, starting_hover
from offboard.link import Event, MavLink
from offboard.model import VehicleModel
from offboard.outcome import ExitCode, MissionAbort
from offboard.vehicle_checks import gcs_failsafe_gap, hover_param_doubt

MAV_PARAM_TYPE_INT32 = 6
HOVER_THRUST_TOLERANCE = 0.1  # relative difference to the model's before a warning


@dataclass
class SetupFindings:
    """What the checks found (the defaults until they ran)."""

    hover_thrust_start: float  # what the flight starts from (starting_hover): the file's at first
    hover_thrust_start_std: float = HoverThrustParams().initial_std
    angle_boost: bool = False  # ArduCopter's ATC_ANGLE_BOOST: thrust sent x cos(tilt)
    companion_failsafe: bool | None = None  # does a dead process end in a landing
    hover_thrust_param_value: float | None = None
    hover_thrust_param_reads: list[float] = field(
        default_factory=list
    )  # the first, one a second later
    hover_thrust_param_doubt: str | None = None  # why it was not taken


class VehicleSetup:
    """The checks of one flight on the vehicle of ``profile``, reading its parameters
    through ``read_param(name, retries=None)``; ``wait_vehicle_s(s)`` lets ``s`` seconds of
    the vehicle's time pass (the link serviced meanwhile)."""

    def __init__(
        self,
        profile: AutopilotProfile,
        link: MavLink,
        model: VehicleModel,
        hover: HoverThrustParams,
        found: SetupFindings,
        *,
        say: Callable[[str], None],
        read_param: Callable[..., float | None],
        wait_vehicle_s: Callable[[float], None],
        on_event: Callable[[Event], None],
        set_thrust_option: bool,
        command_timeout_s: float,
        command_retries: int,
    ) -> None:
        self.profile = profile
        self.link = link
        self.model = model
        self.hover = hover
        self.found = found
        self.say = say
        self.read_param = read_param
        self.wait_vehicle_s = wait_vehicle_s
        self.on_event = on_event
        self.set_thrust_option = set_thrust_option
        self.command_timeout_s = command_timeout_s
        self.command_retries = command_retries

    def before_arming(self) -> None:
        """The thrust option, the angle boost, the companion failsafe."""
        self._check_thrust_option()
        self._check_angle_boost()
        self._check_companion_failsafe()

    def _check_angle_boost(self) -> None:
        """ArduCopter's ATC_ANGLE_BOOST (on by default) divides the thrust of GUIDED's
        attitude setpoints by the cosine of the target tilt: on, or unreadable (then
        taken as its default), the process sends thrust x cos(tilt) (vehicle_checks.unboosted)."""
        name = self.profile.angle_boost_param
        if name is None:
            return
        value = self.read_param(name)
        self.found.angle_boost = value is None or int(value) != 0
        if value is None:
            self.say(f"could not read {name}: taken as on (its default); thrust sent x cos(tilt)")
        elif self.found.angle_boost:
            self.say(f"{name} = {int(value)}: {self.profile.fly_mode_name} divides the thrust by "
                     f"cos(tilt); thrust sent x cos(tilt)")  # fmt: skip
        else:
            self.say(f"{name} = 0: thrust sent as the law's")

    def _check_companion_failsafe(self) -> None:
        """Warn unless the vehicle's GCS failsafe lands it when this process dies (ArduPilot
        in GUIDED: the last setpoint for GUID_TIMEOUT, then its height held, armed, for good)."""
        if self.profile.gcs_failsafe_params is None:
            return
        enable_name, sysid_name, old_sysid_name, hi_name = self.profile.gcs_failsafe_params
        enable = self.read_param(enable_name)
        sysid, sysid_param, high = None, sysid_name, None
        if enable is not None and int(enable) != 0:
            sysid = self.read_param(sysid_name)
            if sysid is None:  # SYSID_MYGCS, without a range, before its 2025 rename
                sysid, sysid_param = self.read_param(old_sysid_name, retries=1), old_sysid_name
            else:
                high = self.read_param(hi_name, retries=1)
        own = self.link.system_id
        gap = gcs_failsafe_gap(enable, sysid, high, own, sysid_param)
        self.found.companion_failsafe = gap is None
        if gap is None:
            self.say(f"{enable_name} {int(enable or 0)}: the vehicle's GCS failsafe lands it if flmpc "
                     f"(system {own}) stops sending heartbeats")  # fmt: skip
            return
        self.say(f"warning: {gap}: if this process dies in flight, the vehicle flies its last setpoint "
                 f"for GUID_TIMEOUT, then holds its height, armed, in {self.profile.fly_mode_name}; for a "
                 f"landing set {enable_name} 5 (Land) and {sysid_param} {own} (docs/ardupilot.md)")  # fmt: skip

    def _check_thrust_option(self) -> None:
        """The profile's thrust option must be set (ArduPilot reads
        SET_ATTITUDE_TARGET.thrust as a climb rate without GUID_OPTIONS bit 3). It is
        set only when asked (``set_thrust_option``), and then read back."""
        if self.profile.thrust_option is None:
            return
        name, bit = self.profile.thrust_option
        value = self.read_param(name)
        if value is None:
            raise MissionAbort(
                ExitCode.VEHICLE_SETUP, f"could not read {name} from the vehicle (no PARAM_VALUE)"
            )
        current = int(value)
        if current & bit:
            self.say(
                f"{name} = {current}: bit {bit.bit_length() - 1} ({bit}) set, thrust is normalised thrust"
            )
            return
        wanted = current | bit
        if not self.set_thrust_option:
            raise MissionAbort(ExitCode.VEHICLE_SETUP,
                               f"{name} is {current}: bit {bit.bit_length() - 1} (value {bit}) is not set, so "
                               f"{self.profile.fly_mode_name} reads SET_ATTITUDE_TARGET's thrust as a climb rate; "
                               f"set {name} to {wanted} on the vehicle (MAVProxy: param set {name} {wanted}), "
                               f"or run with --set-guid-options")  # fmt: skip
        answer = self.link.set_param(name, float(wanted), MAV_PARAM_TYPE_INT32, timeout_s=self.command_timeout_s,
                                     retries=self.command_retries, on_event=self.on_event)  # fmt: skip
        back = self.read_param(name)
        if answer is None or back is None or not int(back) & bit:
            raise MissionAbort(ExitCode.VEHICLE_SETUP,
                               f"setting {name} to {wanted} did not hold (the vehicle answers "
                               f"{'nothing' if back is None else int(back)})")  # fmt: skip
        self.say(f"{name} set from {current} to {int(back)} (read back)")

    def hover_thrust(self) -> None:
        """Once airborne (ArduPilot learns MOT_THST_HOVER in flight, slowly): the
        vehicle's hover thrust parameter against the airframe file's, and the one the
        flight starts from (``cfg.hover_thrust``; estimated in flight by default)."""
        name = self.profile.hover_thrust_param
        if name is None:
            return
        value = self.read_param(name)
        self.found.hover_thrust_param_value = value
        self.found.hover_thrust_param_doubt = self._hover_param_doubt(name, value)
        model = self.model.hover_thrust_normalized
        hover = self.hover
        value = self.found.hover_thrust_param_value  # read again a second later, if it was
        taken = None if self.found.hover_thrust_param_doubt else value
        self.found.hover_thrust_start, self.found.hover_thrust_start_std = starting_hover(
            hover, model, taken
        )
        flown = {"estimate": f"estimated in flight from {self.found.hover_thrust_start:.3f}",
                 "vehicle": f"held at {self.found.hover_thrust_start:.3f}",
                 "file": "held at the file's"}[hover.source]  # fmt: skip
        if value is None:
            self.say(f"warning: could not read {name}; hover thrust {flown}")
            return
        if self.found.hover_thrust_param_doubt:
            self.say(f"{self.found.hover_thrust_param_doubt}; not taken as the vehicle's hover thrust: the "
                     f"airframe file's is {model:.3f}, hover thrust {flown}")  # fmt: skip
            return
        if not plausible_hover(value) or abs(value - model) > HOVER_THRUST_TOLERANCE * model:
            self.say(f"warning: {name} {value:.3f}, the airframe file's hover thrust {model:.3f} "
                     f"({100.0 * (value - model) / model:+.0f} %); hover thrust {flown} "
                     f"(controller.hover_thrust.source: {hover.source}). {self.profile.hover_thrust_note}; "
                     f"a vehicle that is not the file's (payload, battery) flies, but the file's mass_kg "
                     f"and thrust_coeff_n_s2 are what the law's model is made of")  # fmt: skip
        else:
            self.say(
                f"{name} {value:.3f}, the airframe file's hover thrust {model:.3f}; hover thrust {flown}"
            )

    def _hover_param_doubt(self, name: str, value: float | None) -> str | None:
        """Why the hover thrust parameter just read is not the vehicle's yet (ArduPilot:
        its default, or still being learned; offboard.vehicle_checks), None if it is. A
        value that is not a default is read again after a second of the vehicle's own
        level hover (GUIDED's, after the takeoff) to see whether it moves."""
        learn_name = self.profile.hover_learn_param
        self.found.hover_thrust_param_reads = [] if value is None else [value]
        if learn_name is None or value is None:
            return None
        learn = self.read_param(learn_name)
        reads = [value]
        doubt = hover_param_doubt(name, learn, reads, self.profile.hover_param_defaults)
        if doubt is None and not (learn is not None and int(learn) == 0):
            self.wait_vehicle_s(1.0)
            again = self.read_param(name)
            if again is not None:
                reads.append(again)
                self.found.hover_thrust_param_value = again
            doubt = hover_param_doubt(name, learn, reads, self.profile.hover_param_defaults)
        self.found.hover_thrust_param_reads = reads
        return doubt
