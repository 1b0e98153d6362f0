"""kbplan: trajectory planning for hydraulic knuckle boom cranes.

Implements Wang et al., "Trajectory Planning for a Knuckle Boom Crane Using Differential Dynamic
Programming" (SIMULTECH 2025): a 10-coordinate multibody crane with 4 loop-closure constraints,
Baumgarte-stabilized, planned with Gauss-Newton DDP and a relaxed log barrier, with Ipopt on the
DAE for comparison.
"""

from kbplan.errors import KbplanError, ScenarioError, UnreachableError
from kbplan.ocp.scenario import load_scenario, loads_scenario, scenario_from_data
from kbplan.planner import Verified, build_model, compare, plan, plan_verified
from kbplan.version import __version__

__all__ = ["KbplanError", "ScenarioError", "UnreachableError", "Verified", "build_model",
           "compare", "load_scenario", "loads_scenario", "plan", "plan_verified",
           "scenario_from_data", "__version__"]
