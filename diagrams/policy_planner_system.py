"""The closed-loop optimal policy as a Drake planner system (``planner: !OptimalPolicy``).

The same system as the online Ray Shooting planner (``planner_system``), with the
policy's stepper (``scancell.planning.optimal_policy.OptimalPolicyStepper``) in
place of the rays: at each scan step it reads the measured table state, estimates
the speed from it and the state its last command leads to (``estimate_state``, the
prediction read from the decisions kept in its state), and asks the policy for the
step to location k+1 (an acceleration, or a pause to the landing angle the
cost-to-go chooses).  The cost-to-go tables, and with ``follow_optimum`` the refined
offline optimum the policy rejoins, are computed once, when the system is built;
the per-step decision reads them at the estimated continuous state.
"""


# No ``from __future__ import annotations`` here: Drake's yaml_load_typed reads the
# config's field types, which must be real types, not strings.
import dataclasses as dc

from scancell.diagrams.planner_system import RayShootingPlannerSystem


@dc.dataclass
class OptimalPolicy:
    """The closed-loop optimal policy: backward-DP cost-to-go tables, used online.

    speed_steps: speed cells from 0 to omega_max of the tables' lattice; n_actions:
    accelerations tried per step; horizon: steps each is held before the tables
    price the state; max_table_mb: the tables' memory bound (the lattice is coarsened
    to fit); follow_optimum: compute the refined offline optimum when the diagram is
    built and rejoin it where that is cheapest (seconds at build time on a long scan);
    rejoin_time: the shortest rejoin span (s); speed_noise_deg_s: the rms noise of
    the table's speed measurement the estimator expects (0: none)."""

    speed_steps: int = 10
    n_actions: int = 41
    horizon: int = 8
    max_table_mb: float = 400.0
    follow_optimum: bool = True
    rejoin_time: float = 1.6
    speed_noise_deg_s: float = 0.5

    def problems(self):
        """(field, why) for every value out of range (the scenario check names them)."""
        out = []
        if not (2 <= self.speed_steps <= 60):
            out.append(("planner.speed_steps", f"must be in [2, 60], got {self.speed_steps}"))
        if not (3 <= self.n_actions <= 1001):
            out.append(("planner.n_actions", f"must be in [3, 1001], got {self.n_actions}"))
        if not (1 <= self.horizon <= 1000):
            out.append(("planner.horizon", f"must be in [1, 1000], got {self.horizon}"))
        if not (1.0 <= self.max_table_mb <= 16000.0):
            out.append(("planner.max_table_mb", f"must be in [1, 16000], got {self.max_table_mb}"))
        if not (0.01 <= self.rejoin_time <= 600.0):
            out.append(("planner.rejoin_time", f"must be in [0.01, 600] s, got {self.rejoin_time}"))
        if not (0.0 <= self.speed_noise_deg_s <= 90.0):
            out.append(("planner.speed_noise_deg_s", f"must be in [0, 90] deg/s, got {self.speed_noise_deg_s}"))
        return out

    def params(self):
        from scancell.planning.optimal_policy import OptimalPolicyParams
        from scancell.units import deg_to_rad

        return OptimalPolicyParams(speed_steps=self.speed_steps, n_actions=self.n_actions, horizon=self.horizon,
                                   max_table_bytes=self.max_table_mb * 1e6, rejoin_time=self.rejoin_time,
                                   speed_noise=deg_to_rad(self.speed_noise_deg_s))


class OptimalPolicyPlannerSystem(RayShootingPlannerSystem):
    """The closed-loop optimal policy at the scan's time step.

    .. pydrake_system::

        name: OptimalPolicyPlannerSystem
        input_ports:
        - table.position_measured
        - table.velocity_measured
        output_ports:
        - table.command
        - planner.progress
        - planner.plan
        - planner.phase

    Ports, phases and commands are those of ``RayShootingPlannerSystem``; only the
    decision differs: the policy's ``step`` from the estimated state.
    """

    def __init__(self, stepper, theta0: float, resume_time: float = 1.0, retract_time: float = 0.0):
        from scancell.planning.optimal_policy import OptimalPolicyStepper

        if not isinstance(stepper, OptimalPolicyStepper):
            raise TypeError(f"OptimalPolicyPlannerSystem needs an OptimalPolicyStepper, got {type(stepper).__name__}")
        super().__init__(stepper, theta0, resume_time, retract_time)

    def _decide(self, m, theta: float, omega: float):
        # The state the last decision leads to, if it was the step into this location
        # (none at the start or after a pause): kept in the Context's memory.
        predicted = None
        if m.steps and int(m.steps[-1][1]) == m.k - 1 and not m.steps[-1][7]:
            predicted = (m.steps[-1][5], m.steps[-1][6])
        return self.stepper.decide(m.k, (theta, omega), predicted)
