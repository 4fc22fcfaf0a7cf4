"""``SitlServer``: a ``Vehicle`` on the wire. It joins the transport (``wire``), the
encoders (``telemetry``) and the handlers (``commands``, ``setpoints``, ``parameters``,
``services``), schedules the telemetry streams, and runs the loop in real time or in
lockstep with the api peer (``docs/lockstep.md``)."""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as ml
from pymavlink.dialects.v20.common import MAVLink_message as Message

from sitl_plant.lockstep import SPIN_BACKOFF_WAITS, GateEvent, LockstepGate
from sitl_plant.mavlink.commands import Commands
from sitl_plant.mavlink.config import API_RATES_HZ, GCS_RATES_HZ, SitlWireConfig, interval_us
from sitl_plant.mavlink.ftp import Ftp
from sitl_plant.mavlink.log_service import LogService
from sitl_plant.mavlink.missions import Missions
from sitl_plant.mavlink.parameters import Parameters
from sitl_plant.mavlink.pilot import Pilot
from sitl_plant.mavlink.protocol import Address, WireEvent
from sitl_plant.mavlink.services import Services
from sitl_plant.mavlink.setpoints import Setpoints
from sitl_plant.mavlink.signing import SignatureCheck, stderr_warning
from sitl_plant.mavlink.telemetry import Telemetry
from sitl_plant.mavlink.wire import Link, Stream, Wire
from sitl_plant.onboard_files import OnboardFiles

if TYPE_CHECKING:
    from sitl_plant.vehicle import Vehicle

_ODOMETRY = ml.MAVLINK_MSG_ID_ODOMETRY


class SitlServer:
    """MAVLink front end of a ``sitl_plant.vehicle.Vehicle`` (PX4-like; ``sitl_plant.mavlink``).

    ``run(duration_s)`` serves until the simulated duration has passed or
    ``request_stop()`` is called (e.g. from a signal handler). For tests and tools,
    ``tick()`` advances one lockstep period and sends what is due, and ``poll(timeout_s)``
    handles what has arrived. ``counters`` counts ``WireEvent``s (drops by reason,
    lockstep timeouts, ...). ``t_us`` is the simulated time in microseconds.

    With ``config.signing_key`` every frame sent is signed and every frame received is
    checked (``sitl_plant.mavlink``); ``warn`` gets the rate-limited drop warnings
    (default: stderr). ``signing_timestamp`` is the next signing timestamp (to store at
    exit). ``clock`` is the wall clock the serve loops pace and wait by.
    """

    def __init__(
        self,
        vehicle: Vehicle,
        config: SitlWireConfig | None = None,
        *,
        warn: Callable[[str], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.vehicle = vehicle
        self.clock = clock  # wall-clock seconds: pacing, lockstep waits (tests script it)
        self.config = config if config is not None else SitlWireConfig()
        self.system_id = self.config.system_id
        self.counters: Counter[str] = Counter()
        # simulated time (us); the vehicle may have run before the server took over
        self.t_us = round(float(vehicle.t_s) * 1e6)
        self._period_us = round(self.config.lockstep_period_s * 1e6)
        self._step_us = round(self.config.realtime_step_s * 1e6)
        self._check_step(vehicle)
        self._api_odometry_us = -1
        self._home_sent: Any = None
        self._stop = False
        self._tick_cache: dict[int, Message] = {}
        self._spin_skip = 0  # waits left without spinning (_spin_for_answer)
        unix0_us = int(time.time() * 1e6)
        self.telemetry = Telemetry(vehicle, self.system_id, self.t_us, unix0_us)
        self.gate = LockstepGate(
            timeout_s=self.config.lockstep_timeout_s, resend_s=self.config.lockstep_resend_s
        )
        self.wire = Wire(
            self.config, self.counters, warn if warn is not None else stderr_warning, clock
        )
        self.parameters = Parameters(
            vehicle, self.wire, self.config.params_per_pass, self._send_statustexts
        )
        commands = Commands(vehicle, self.wire, self.telemetry, self._flush_statustexts)
        setpoints = Setpoints(vehicle, self.wire, self._answer_tick, self._send_statustexts)
        services = Services(self.wire, self.telemetry)
        self.missions = Missions(vehicle, self.wire, self.telemetry, self._send_statustexts)
        self.telemetry.encoders[ml.MAVLINK_MSG_ID_MISSION_CURRENT] = (
            self.missions.msg_mission_current
        )
        files = OnboardFiles(vehicle.truth_log, (unix0_us - self.t_us) * 1e-6)
        self.ftp = Ftp(files, self.wire, lambda: self.t_us)
        self.logs = LogService(files, self.wire)
        pilot = Pilot(vehicle, self.wire)
        for handlers in (services, commands, setpoints, pilot, self.parameters, self.missions):
            self.wire.handlers.update(handlers.handlers)
        self.wire.handlers.update(self.ftp.handlers | self.logs.handlers)
        self._configure_streams()

    def _check_step(self, vehicle: Vehicle) -> None:
        physics_rate_hz = getattr(getattr(vehicle, "plant", None), "physics_rate_hz", None)
        if physics_rate_hz is None:
            return
        # the vehicle advances in whole physics steps (its loops tick on their own grid)
        step_us = self._period_us if self.config.lockstep else self._step_us
        steps = step_us * 1e-6 * physics_rate_hz
        if abs(steps - round(steps)) > 1e-6 or steps < 1.0 - 1e-9:
            what = "lockstep_period_s" if self.config.lockstep else "realtime_step_s"
            raise ValueError(
                f"{what} {step_us / 1e6:g} s is not a whole multiple of the physics "
                f"step {1 / physics_rate_hz:g} s"
            )

    def _configure_streams(self) -> None:
        encoders, request_only = self.telemetry.encoders, self.telemetry.request_only
        for link in self.wire.links:
            rates = API_RATES_HZ if link is self.api else GCS_RATES_HZ
            for msg_id in encoders:
                if msg_id in request_only:
                    continue
                rate = rates.get(msg_id)
                link.streams[msg_id] = Stream(msg_id, interval_us(rate) if rate else -1)
            if self.config.lockstep and link is self.api:
                # the lockstep peer answers every ODOMETRY: one per tick by default
                period_us = round(self.config.lockstep_period_s * 1e6)
                link.streams[ml.MAVLINK_MSG_ID_ODOMETRY].default_us = period_us
                link.streams[ml.MAVLINK_MSG_ID_ODOMETRY].interval_us = period_us
            # lockstep is about speed: the ground station link sends only HEARTBEAT until
            # a ground station speaks (QGC / MAVProxy answer the first heartbeat)
            link.quiet = (
                self.config.lockstep and link is self.gcs and self.config.gcs_quiet_in_lockstep
            )
            link.update_active()

    # -- lifecycle --------------------------------------------------------------------

    @property
    def api(self) -> Link:
        return self.wire.api

    @property
    def gcs(self) -> Link | None:
        return self.wire.gcs

    @property
    def signature_check(self) -> SignatureCheck | None:
        return self.wire.signature_check

    @property
    def local_ports(self) -> dict[str, int]:
        """Bound local UDP port of each link (useful with local port 0)."""
        return self.wire.local_ports

    @property
    def peers(self) -> dict[str, Address | None]:
        return self.wire.peers

    def request_stop(self) -> None:
        """Make ``run`` return at its next loop pass (safe from a signal handler)."""
        self._stop = True
        self.wire.wake()

    @property
    def signing_timestamp(self) -> int:
        """The next signing timestamp any link would use (0 without signing): store it
        at exit and start the next run past it (``SitlWireConfig.signing_initial_timestamp``)."""
        return self.wire.signing_timestamp

    def close(self) -> None:
        self.wire.close()

    def __enter__(self) -> SitlServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def time_boot_ms(self) -> int:
        return self.t_us // 1000

    # -- running ----------------------------------------------------------------------

    def run(self, duration_s: float | None = None) -> None:
        """Serve until ``duration_s`` of simulated time has passed (None: until
        ``request_stop``), in lockstep or in real time as configured."""
        end_us = None if duration_s is None else self.t_us + round(duration_s * 1e6)
        if self.config.lockstep:
            self._run_lockstep(end_us)
        else:
            self._run_realtime(end_us)

    def _run_realtime(self, end_us: int | None) -> None:
        """Simulated time follows the wall clock times ``speed_factor``: fixed vehicle
        steps, and the loop sleeps only in ``select()``."""
        step_us = self._step_us
        speed_us = self.config.speed_factor * 1e6  # simulated us per wall second
        max_behind_us = round(self.config.max_catch_up_s * 1e6)
        clock = self.clock
        wall0, sim0 = clock(), self.t_us
        self._send_due()
        self.wire.flush()
        while not self._stop and (end_us is None or self.t_us < end_us):
            target_us = sim0 + (clock() - wall0) * speed_us
            if target_us - self.t_us > max_behind_us:
                # the machine cannot keep up: drop the backlog rather than sprint after it
                self.counters[WireEvent.REALTIME_OVERRUN] += 1
                wall0, sim0 = clock(), self.t_us
                target_us = self.t_us + step_us
            while self.t_us + step_us <= target_us and not self._stop:
                self._advance(step_us)
                if end_us is not None and self.t_us >= end_us:
                    return
            timeout = wall0 + (self.t_us + step_us - sim0) / speed_us - clock()
            if self.parameters.pending():
                timeout = min(timeout, 0.001)
            self.poll(max(0.0, timeout))

    def _run_lockstep(self, end_us: int | None) -> None:
        """Tick, send, wait for the peer's answer (``docs/lockstep.md``)."""
        gate = self.gate
        clock = self.clock
        if gate.sent_ms < 0:
            self._send_due()  # the first tick's telemetry, at the start time
            self.wire.flush()
        while not self._stop and (end_us is None or self.t_us < end_us):
            if gate.answered:
                gate.end_wait()
                self._advance(self._period_us)
                self.poll(0.0)  # a fast peer's answer, commands: without waiting
                continue
            now = clock()
            gate.start_wait(now)
            if gate.timed_out(now):
                self.counters[WireEvent.LOCKSTEP_TIMEOUT] += 1
                continue
            if gate.due_resend(now):
                self._resend_awaited()
            if self._spin_for_answer(now):
                continue
            deadline = gate.deadline_s()
            timeout = 0.5 if deadline is None else deadline - now
            if self.parameters.pending():
                timeout = min(timeout, 0.001)
            self.poll(max(0.0, timeout))

    def _spin_for_answer(self, now: float) -> bool:
        """Look for the peer's answer without sleeping, up to ``lockstep_spin_s`` after
        the wait began; True when something arrived. A wait that outlasts the spin (a
        slow or starved peer) turns spinning off for the next ``SPIN_BACKOFF_WAITS``
        waits: on a loaded machine the spin would only take CPU from the peer."""
        spin = self.config.lockstep_spin_s
        started = self.gate.wait_started_s
        if spin <= 0.0 or started is None or now - started > spin:
            return False
        if self._spin_skip > 0:
            self._spin_skip -= 1
            return False
        clock = self.clock
        end = started + spin
        while clock() < end:
            if self.poll(0.0) or self._stop:  # (a stop request's wake-up is read here)
                return True
        self._spin_skip = SPIN_BACKOFF_WAITS
        return False

    def tick(self, period_us: int | None = None) -> None:
        """One lockstep tick without waiting: advance the vehicle ``period_us`` (default
        the configured period) and send the telemetry due."""
        self._advance(self._period_us if period_us is None else period_us)

    def _resend_awaited(self) -> None:
        """While waiting for the peer: the awaited tick's ODOMETRY again (a lost datagram
        then still gets its tick) and, until the peer's first answer, HEARTBEAT (a peer
        that starts late finds the vehicle). Not after: an extra heartbeat, sent when the
        wall clock says, could show a peer a mode change ticks early (not deterministic)."""
        if not self.gate.peer_seen:
            for link in self.wire.links:
                self.wire.send(link, self.telemetry.msg_heartbeat())
        if self._api_odometry_us == self.t_us:
            self.wire.send(self.api, self.telemetry.msg_odometry())
        self.wire.flush()

    def _advance(self, step_us: int) -> None:
        """Step the vehicle, then send its statustexts and the telemetry now due."""
        self.vehicle.step(step_us * 1e-6)
        self.t_us += step_us
        self.telemetry.at(self.t_us)
        self._flush_statustexts()
        self.missions.after_step()
        self.ftp.after_step()
        self.logs.after_step()
        home = self.telemetry.home()
        if home != self._home_sent:
            # a new home goes out at once (PX4 waits for its 0.5 Hz stream; MAVSDK's
            # health.is_home_position_ok would then lag the arming checks by up to 2 s)
            self._home_sent = home
            msg = self.telemetry.msg_home_position()
            if msg is not None:
                self.wire.send_all(msg)
        self._send_due()
        if self.parameters.pending():
            self.parameters.send_bursts()
        self.wire.flush()

    def poll(self, timeout_s: float = 0.0) -> int:
        """Wait up to ``timeout_s`` (wall) for datagrams and handle all that arrived;
        returns the number of datagrams handled."""
        handled = self.wire.poll(timeout_s)
        if handled:
            self.parameters.send_bursts()
            self.wire.flush()
        return handled

    def _answer_tick(self, link: Link, time_boot_ms: int) -> None:
        """A setpoint's stamp, heard by the lockstep gate when it came on the api link."""
        if link is not self.api or not self.config.lockstep:
            return
        if self.gate.answer(time_boot_ms) is GateEvent.FUTURE:
            self.counters[WireEvent.LOCKSTEP_FUTURE_STAMP] += 1

    # -- output -------------------------------------------------------------------------

    def _send_due(self) -> None:
        """Every stream whose time has come, on every link (at most one per stream per
        call: a rate above the step rate is capped by it). A message due on both links
        in the same step is encoded once."""
        t = self.t_us
        cache = self._tick_cache
        cache.clear()
        api = self.api
        encoders = self.telemetry.encoders
        for link in self.wire.links:
            for stream in link.active:
                if t < stream.next_us:
                    continue
                msg_id = stream.msg_id
                stream.next_us += stream.interval_us
                if stream.next_us <= t:
                    stream.next_us = t + stream.interval_us
                msg = cache.get(msg_id)
                if msg is None:
                    try:
                        msg = encoders[msg_id]()
                    except Exception:  # a bug in one message must not stop the vehicle
                        self.counters[WireEvent.ENCODE_ERROR] += 1
                        continue
                    if msg is None:
                        continue  # nothing to report (no home yet, no position setpoint)
                    cache[msg_id] = msg
                self.wire.send(link, msg)
                if msg_id == _ODOMETRY and link is api:
                    self._api_odometry_us = t
        self.gate.sent(t // 1000, awaits_answer=self._api_odometry_us == t)

    def _send_statustexts(self, texts: Iterable[tuple[int, str]]) -> None:
        """STATUSTEXT on every link."""
        for msg in self.telemetry.statustexts(texts):
            self.wire.send_all(msg)

    def _flush_statustexts(self) -> None:
        texts = self.vehicle.pop_statustexts()
        if texts:
            self._send_statustexts(texts)
