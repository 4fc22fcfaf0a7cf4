"""PX4's multicopter control cascade, ported to Python: the SITL vehicle's autopilot,
one module per PX4 controller as PX4's own source tree has them.

A faithful re-implementation (not a copy) of the structure, formulas and normalisation of
PX4 (v1.15+ layout), with PX4's default gains:

- ``position``: ``mc_pos_control`` PositionControl (position P -> velocity PID in
  acceleration units -> acceleration -> thrust vector) and ``ControlMath``'s
  ``bodyzToAttitude`` (``thrust_to_attitude``).
- ``attitude``: ``mc_att_control`` AttitudeControl (quaternion error on a reduced,
  tilt-priority attitude, yaw weight ``MC_YAW_WEIGHT``, yaw-rate feed-forward).
- ``rate``: ``mc_rate_control`` / ``lib/rate_control`` (PID with K, FF, integrator limit
  and saturation anti-windup) plus the module's yaw torque low-pass.
- ``allocation``: ``control_allocator`` with ``ActuatorEffectivenessRotors``,
  ``ControlAllocationPseudoInverse`` normalisation and
  ``ControlAllocationSequentialDesaturation`` (``MC_AIRMODE``).
- ``inner_loop``: gyro filtering as ``sensors/vehicle_angular_velocity`` (2nd-order
  Butterworth ``IMU_GYRO_CUTOFF`` on the rate, ``IMU_DGYRO_CUTOFF`` on its derivative),
  then attitude -> rate -> allocator -> rotor speeds for ``Plant.step``.
- ``filters``: PX4 mathlib's filters; ``control_params``: ``Px4Params``, the parameters
  all of them read. The quaternion constructions of PX4's matrix library are in
  ``sitl_plant.quat``, the plain-float vector helpers in ``sitl_plant.floats``.

Frames: world NED, body FRD, quaternions ``q_wxyz`` Hamilton body -> world (as PX4).
Everything is pure: no clocks, no I/O; every time step ``dt_s`` is passed in.

Units: parameters keep PX4's units (angles and angular rates in degrees, as in the
parameter files); every function argument and return value is SI (rad, rad/s, m, m/s).
"Normalised torque" and "normalised thrust" are PX4's ``vehicle_torque_setpoint`` and
``vehicle_thrust_setpoint`` units: a motor command ``u`` in [0, 1] gives rotor thrust
``u * max_rotor_thrust`` (linear, ``THR_MDL_FAC = 0``).
"""
