"""The safety filters by name, and the rule the controller builds its filter (and shield) by.

Every filter answers one call, `apply(FilterInput) -> FilterOutput` (`jssa.safety`), whatever
it looks at: the critical pair alone (jssa, ssa, none, cbf), the other pairs nearby too (ssm and
the multi-pair jssa take them from `candidate_pairs`), or every meaningful pair (the default
guard, `jssa.guard`). This module sits above the filters' own modules: it imports them, and none
of them imports it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .baselines import CBFFilter, SSMFilter
from .guard import GuardFilter, GuardParams
from .multi import CONSTRAINTS, MultiJSSAFilter
from .robot import RobotModel
from .safety import ALGORITHMS, IndexParams, InvalidParameter, JSSAFilter, NoFilter, SafetyFilter, SSAFilter
from .shield import BrakingShield

if TYPE_CHECKING:
    from .compiled import SerialChain
    from .geometry import DistanceModel

FILTERS: dict[str, type[SafetyFilter]] = dict(zip(ALGORITHMS, (JSSAFilter, SSAFilter, NoFilter, SSMFilter,
                                                                CBFFilter), strict=True))
"""The paper's filters and the baselines by name (`ALGORITHMS`, the names a scenario file, the
command line and the page take)."""


def make_filter(name: str, robot: RobotModel, params: IndexParams, tau: float) -> SafetyFilter:
    """The filter `name` of FILTERS with its default parameters (InvalidParameter if unknown)."""
    if name not in FILTERS:
        raise InvalidParameter(f"unknown algorithm {name!r}: choose one of {', '.join(FILTERS)}")
    return FILTERS[name](robot, params, tau)


def controller_filter(name: str, robot: RobotModel, params: IndexParams, tau: float, *, paper: bool,
                      constraints: str, activation: float, guard: GuardParams, distance: DistanceModel,
                      chain: SerialChain | None = None, task: str = "home",
                      ) -> tuple[SafetyFilter, BrakingShield | None]:
    """The controller's (filter, shield) for algorithm `name`:

    - jssa, not `paper`: the default guard (`GuardFilter`) behind the braking shield (built on
      `distance`'s movable capsules and people);
    - jssa, `paper`, `constraints` = all: the multi-pair JSSA (rows for pairs within `activation`, m);
    - otherwise the paper's filter or baseline of FILTERS, and no shield.

    `chain`: the robot's compiled chain for the guard and shield, and for every filter's critical
    point kinematics (None: the Python reference);
    `task`: the controller's task, told to the filter (`SafetyFilter.set_task`). Raises InvalidParameter for an unknown name or constraints (nothing is built then)."""
    if constraints not in CONSTRAINTS:
        raise InvalidParameter(f"constraints = {constraints!r}: choose single or all")
    if name == "jssa" and not paper:
        shield = BrakingShield(robot, distance.movable, distance.human_radii, params.d_min, guard.shield_margin, tau,
                               chain=chain)
        f = GuardFilter(robot, params, tau, guard, chain=chain)
    elif constraints == "all" and name == "jssa":
        f, shield = MultiJSSAFilter(robot, params, tau, activation), None
    else:
        f, shield = make_filter(name, robot, params, tau), None
    f.use_compiled(chain)
    f.set_task(task)
    return f, shield
