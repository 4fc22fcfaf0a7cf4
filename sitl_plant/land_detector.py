"""PX4's multicopter land detector (``land_detector``): ground contact -> maybe landed
-> landed, with ``systemlib::Hysteresis`` on each stage. Pure: the time is passed in."""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl_plant.params import ParamTable

CLOSE_TO_GROUND_M = 1.0  # land detector: distance sensor threshold (PX4 1 m)


class Hysteresis:
    """PX4 ``systemlib::Hysteresis``: the state follows the request once it has been
    requested continuously for the delay of that direction."""

    def __init__(self, initial: bool, delay_to_true_s: float = 0.0, delay_to_false_s: float = 0.0):
        self.state = initial
        self.delay_to_true_s = delay_to_true_s
        self.delay_to_false_s = delay_to_false_s
        self._since: float | None = None

    def update(self, requested: bool, t_s: float) -> bool:
        if requested == self.state:
            self._since = None
            return self.state
        if self._since is None:
            self._since = t_s
        delay = self.delay_to_true_s if requested else self.delay_to_false_s
        if t_s - self._since >= delay - 1e-9:
            self.state = requested
            self._since = None
        return self.state


@dataclass(frozen=True)
class LandDetectorInput:
    armed: bool
    vz_m_s: float  # NED, + down
    vxy_m_s: float  # horizontal speed
    thrust_norm: float  # collective thrust commanded, 0..1
    rates_xy_rad_s: float  # norm of the roll / pitch rate
    specific_force_m_s2: float  # |accelerometer|
    height_above_ground_m: float  # distance sensor
    climb_rate_controlled: bool  # position / velocity controlled modes
    in_descend: bool  # vertical velocity setpoint downwards


@dataclass(frozen=True)
class LandDetection:
    landed: bool
    maybe_landed: bool
    ground_contact: bool
    freefall: bool


class LandDetector:
    """PX4's multicopter land detector: ground contact (low thrust, no vertical or
    horizontal motion, commanded descent, close to the ground) -> maybe landed (minimal
    thrust, no rotation) -> landed, each stage held ``LNDMC_TRIG_TIME / 3``. Leaving a
    stage is immediate (that is the takeoff detection). Disarmed counts as landed.

    The low-thrust threshold is 60 % of the way from ``MPC_THR_MIN`` to
    ``MPC_THR_HOVER``, PX4's value with a valid hover-thrust estimate (the vehicle knows
    its hover thrust exactly).
    """

    def __init__(self, params: ParamTable) -> None:
        self._params = params
        self.ground_contact = Hysteresis(True)
        self.maybe_landed = Hysteresis(True)
        self.landed = Hysteresis(True)
        self.freefall = Hysteresis(False)
        self._apply_params()

    def _apply_params(self) -> None:
        stage = self._params.get_float("LNDMC_TRIG_TIME") / 3.0
        self.ground_contact.delay_to_true_s = stage
        self.maybe_landed.delay_to_true_s = stage
        self.landed.delay_to_true_s = stage
        self.freefall.delay_to_true_s = self._params.get_float("LNDMC_FFALL_TTRI")

    @property
    def state(self) -> LandDetection:
        return LandDetection(
            self.landed.state,
            self.maybe_landed.state,
            self.ground_contact.state,
            self.freefall.state,
        )

    def update(self, t_s: float, inp: LandDetectorInput) -> LandDetection:
        p = self._params
        self._apply_params()
        thr_min = p.get_float("MPC_THR_MIN")
        hover = p.get_float("MPC_THR_HOVER")
        self.freefall.update(inp.specific_force_m_s2 < p.get_float("LNDMC_FFALL_THR"), t_s)
        self.ground_contact.update(self._ground_contact(inp, thr_min, hover), t_s)
        self.maybe_landed.update(self._maybe_landed(inp, thr_min, hover), t_s)
        self.landed.update(self.maybe_landed.state if inp.armed else True, t_s)
        return self.state

    def _ground_contact(self, inp: LandDetectorInput, thr_min: float, hover: float) -> bool:
        if not inp.armed:
            return True
        p = self._params
        vz_max = p.get_float("LNDMC_Z_VEL_MAX")
        if self.maybe_landed.state:
            vz_max *= 2.5  # wider once maybe landed, as PX4
        vertical = abs(inp.vz_m_s) > vz_max
        horizontal = inp.vxy_m_s > p.get_float("LNDMC_XY_VEL_MAX")
        low_thrust = inp.thrust_norm <= thr_min + (hover - thr_min) * 0.6
        contact = low_thrust
        if inp.climb_rate_controlled and not (self.maybe_landed.state or self.landed.state):
            contact = contact and inp.in_descend  # must be commanded down to touch down
        close = inp.height_above_ground_m < CLOSE_TO_GROUND_M
        return close and contact and not horizontal and not vertical

    def _maybe_landed(self, inp: LandDetectorInput, thr_min: float, hover: float) -> bool:
        if not inp.armed:
            return True
        p = self._params
        if inp.climb_rate_controlled:
            minimal = thr_min + (hover - thr_min) * 0.1
        else:
            minimal = p.get_float("MPC_MANTHR_MIN") + 0.01
        if inp.thrust_norm > minimal or self.freefall.state:
            return False
        rot_max = math.radians(p.get_float("LNDMC_ROT_MAX"))
        if self.maybe_landed.state:
            rot_max *= 2.5
        if inp.rates_xy_rad_s > rot_max:
            return False
        return self.ground_contact.state
