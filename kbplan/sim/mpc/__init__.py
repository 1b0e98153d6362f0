"""Receding-horizon DDP in the loop: the continuous crane (``kbplan.sim.plant.Plant``, the one
``kbplan.sim.execute`` runs plans on) controlled by replanning every period.

Every period P (a whole multiple of the plan's dt) the loop (``loop.run_mpc``)

1. measures the plant's state (plus seeded Gaussian noise, optional) and predicts it one
   control delay ahead with the controller's own model (the nominal crane, the commands
   already sent, one RK4 step per held command) when there is a delay; the payload mass (and
   cable length) is fitted to the measured motion (``estimator.Estimator``);
2. the controller (``controller.Controller``, on the solver's public iteration API) shifts
   its previous solution by the time elapsed, rolls the shifted controls out from the new
   start with the shifted gains (the warm start) and improves it with DDP on the receding
   horizon: one iteration (``rti``) or iterations until the stage converges or a time budget
   runs out (``converge``); with the goal as a constraint (``task.goal_constraint``) its
   goal rows carry the offline plan's multipliers and penalty (``goal: plan``), so the
   replanned motion is held to the goal as the plan was, or the terminal cost alone
   (``goal: soft``);
3. sends the plan's controls for the next period (held, zoh; foh through the valve). A cycle
   whose measured time exceeds the period is an overrun: its plan is discarded and the plant
   runs on with the previous plan's next control; the next cycle warm-starts from that plan.

The problem is built and compiled once; start state and obstacle data change per cycle as
data (x0 is X[0] of the rollout, obstacles are numbers in ``w``, set through the problem's
setters). Disturbances the planner does not know (``disturbance``): payload mass and cable
length scale, control delay (the planner knows its length), force gusts on the payload,
obstacles that move differently from what was planned or appear at a given time.
"""

from kbplan.sim.mpc.controller import PARK, Controller, controller_w, final_barrier
from kbplan.sim.mpc.disturbance import (
    Gust,
    MovingSphere,
    mpc_scenario,
    parse_disturbance,
    parse_noise,
    truth_scenario,
)
from kbplan.sim.mpc.estimator import (
    CABLE_STEP,
    PREDICT_STEP,
    Estimator,
    fit_param,
    predict,
    predict_many,
)
from kbplan.sim.mpc.loop import (
    REPLAN_MARGIN,
    ClosedLoop,
    controller_problems,
    judge_whole_crane,
    run_mpc,
)
from kbplan.sim.mpc.settings import GOALS, HORIZONS, MODES, Cycle, MPCRun, MPCSettings
from kbplan.solvers.iterate import shift_plan

__all__ = [
    "CABLE_STEP", "GOALS", "HORIZONS", "MODES", "PARK", "PREDICT_STEP", "REPLAN_MARGIN",
    "ClosedLoop", "Controller", "Cycle", "Estimator", "Gust", "MPCRun", "MPCSettings",
    "MovingSphere", "controller_problems", "controller_w", "final_barrier", "fit_param",
    "judge_whole_crane", "mpc_scenario", "parse_disturbance", "parse_noise", "predict",
    "predict_many", "run_mpc", "shift_plan", "truth_scenario",
]
