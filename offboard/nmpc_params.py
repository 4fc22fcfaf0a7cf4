"""Settings of the nonlinear MPC (``controller.nmpc`` in a mission; docs/nmpc.md).

Kept apart from :mod:`offboard.nmpc` so that a mission loads, and says what is wrong
with it, without CasADi installed.
"""

from __future__ import annotations

from dataclasses import dataclass

from offboard.validation import require

NMPC_SOLVERS = ("rti", "ipopt")
QP_SOLVERS = ("osqp", "qrqp", "hpipm")


@dataclass(frozen=True)
class NmpcParams:
    """``solver``: "rti" (one Gauss-Newton SQP step per control period, warm started from
    the shifted previous solution) or "ipopt" (the full solve, for reference). Horizon and
    sample time default to the FL-MPC's (``controller.mpc``), as do the position,
    velocity, acceleration, jerk, yaw and yaw-rate weights and the tilt bound and thrust headroom; the
    weights here are the NMPC's own inputs and rates."""

    solver: str = "rti"
    # the RTI's QP, through CasADi's conic interface: HPIPM (Riccati recursion over the
    # stages) the fastest, exact; qrqp (CasADi's own) returned steps that broke the input
    # bounds by up to 10 N m on No.1 while reporting success
    qp_solver: str = "hpipm"
    sample_time_s: float | None = None  # None: controller.mpc.sample_time_s
    horizon_steps: int | None = None  # None: controller.mpc.horizon_steps
    # thrust as a share of hover and torque as a share of what the rotors give at hover:
    # units that carry from one airframe to another
    weight_thrust: float = 1.0
    weight_torque: float = 1.0
    weight_rates: float = 0.1  # roll and pitch rates, (rad/s)^-2
    # each torque bounded by this share of what the rotors can add around hover on that axis
    # alone: three axes at full torque at once ask the rotors for more than they have
    torque_fraction: float = 0.3
    # through an autopilot's attitude or rate loop the plan's inputs are commanded body
    # rates, each within this bound (deg/s)
    rate_max_deg_s: float = 90.0
    terminal_factor: float = 10.0  # the last node's state weights, times the stage's
    rk4_steps: int = 1  # RK4 steps per shooting interval
    ipopt_max_iter: int = 100
    ipopt_tol: float = 1e-6
    # a real-time flight's wall-clock limit on one solve (None: 80 % of the control period);
    # in process and in lockstep no solve is ever cut short
    solver_time_limit_s: float | None = None
    # RTI: the QP's terms compiled to C, once per problem (offboard.nmpc_compile: about a
    # minute, then cached); IPOPT: CasADi's own JIT of its functions, at every start
    jit: bool = False

    def _validate(self) -> None:
        require(self.solver in NMPC_SOLVERS, "solver", self.solver, " or ".join(NMPC_SOLVERS))
        require(self.qp_solver in QP_SOLVERS, "qp_solver", self.qp_solver, " or ".join(QP_SOLVERS))
        dt = self.sample_time_s
        require(dt is None or dt > 0, "sample_time_s", dt, "a positive number or null")
        n = self.horizon_steps
        require(n is None or n >= 2, "horizon_steps", n, "an integer >= 2 or null")
        for name in ("weight_thrust", "weight_torque", "weight_rates", "terminal_factor"):
            value = getattr(self, name)
            require(value > 0, name, value, "a positive number")
        fraction = self.torque_fraction
        require(0 < fraction <= 1, "torque_fraction", fraction, "in (0, 1]")
        rate = self.rate_max_deg_s
        require(rate > 0, "rate_max_deg_s", rate, "a positive number")
        require(1 <= self.rk4_steps <= 10, "rk4_steps", self.rk4_steps, "1 to 10")
        require(self.ipopt_max_iter >= 1, "ipopt_max_iter", self.ipopt_max_iter, "an integer >= 1")
        require(0 < self.ipopt_tol < 1, "ipopt_tol", self.ipopt_tol, "0 < tol < 1")
        limit = self.solver_time_limit_s
        require(
            limit is None or limit > 0, "solver_time_limit_s", limit, "a positive number or null"
        )
