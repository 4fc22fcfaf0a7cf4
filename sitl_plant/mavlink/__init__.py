"""The SITL vehicle's MAVLink 2 wire, spoken the way PX4 SITL speaks it.

Two UDP links, as PX4 SITL opens them (``px4-rc.mavlink``):

- ``api`` (offboard API: MAVSDK, our offboard process): sends to ``host:14540 + N``
  from local port ``14580 + N``;
- ``gcs`` (ground station: QGroundControl, MAVProxy): sends to ``host:14550`` from local
  port ``18570 + N`` (PX4 does not shift the GCS port with the instance: every instance
  reaches the ground station on 14550, told apart by its system id ``N + 1``).

Each link answers its peer at the address the peer's packets come from. One
non-blocking socket per link, one ``select()`` loop, no threads. Messages are encoded
with pymavlink (dialect common, MAVLink 2) and sent from system / component ``N+1`` / 1.

Time is simulated time: every rate, every ``time_boot_ms`` and every TIMESYNC is in
vehicle time. ``SitlServer.run()`` either follows the wall clock times ``speed`` (real
time) or runs in lockstep with the api peer (``docs/lockstep.md``, ``sitl_plant.lockstep``).

The modules, in layers (each imports only those above it):

- ``protocol``: message ids, masks and PX4 constants, the ``WireEvent`` counters, the
  messages pymavlink's dialect lacks;
- ``config``: ``SitlWireConfig`` (ports, lockstep, real time, signing) and the default
  stream rates;
- ``signing``: the receiving half of MAVLink 2 signing (``SignatureCheck``);
- ``wire``: sockets, links, peers, datagram parsing, frame queues (``Wire``);
- ``telemetry``: the encoders of every message the vehicle sends (``Telemetry``);
- ``commands``, ``setpoints``, ``pilot``, ``parameters``, ``services``: the handlers of
  what peers send;
- ``server``: ``SitlServer``, which joins them to a ``Vehicle`` and runs the loop.

The wire contents, PX4's measured behaviour they copy and the deviations:
``docs/sitl-wire.md``. This is the only ``sitl_plant`` package that imports pymavlink.

MAVLink 2 signing (``SitlWireConfig.signing_key``, ``docs/signing.md``): with a key the
vehicle signs every frame it sends (one link id per link) and drops every received frame
that is not signed with the key, except unsigned HEARTBEAT and RADIO_STATUS, counting the
drops by reason (``unsigned``, ``bad_signature``, ``replayed``). The check is ours, in the
MAVLink C library's order (signature first, then the stream's timestamp), not pymavlink's,
which records a frame's timestamp before it has checked the signature.
"""
