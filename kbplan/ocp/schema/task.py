"""The scenario's crane reference and its task: start, goal, horizon, integrator."""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import BeforeValidator, Field, model_validator

from kbplan.crane.params import Count, Number, Pos, Real
from kbplan.ocp.schema.base import Strict, Vec3


class CraneRef(Strict):
    preset: str | None = Field(None, description="a shipped crane preset (kbplan/crane/presets/)")
    path: str | None = Field(None, description="a crane YAML file, relative to the scenario")
    overrides: dict[str, Any] = Field(default_factory=dict,
                                      description="partial mapping merged over the crane")

    @model_validator(mode="after")
    def _one_source(self) -> CraneRef:
        if (self.preset is None) == (self.path is None):
            raise ValueError("give exactly one of 'preset' or 'path'")
        return self


class Joints(Strict):
    theta1_deg: Real
    theta2_deg: Real
    theta3_deg: Real
    d4: Real


BoomAngle = Number(ge=-80, le=80)  # deg


class Pose(Strict):
    """A rest pose: a payload position (inverse kinematics) or boom joint values."""

    payload: Vec3 | None = Field(None, description="payload position in the world frame, m")
    joints: Joints | None = None
    outer_boom_angle_deg: BoomAngle | None = \
        Field(None, description="this pose's inverse-kinematics rule (with payload); default "
              "task.outer_boom_angle_deg")

    @model_validator(mode="after")
    def _one(self) -> Pose:
        if (self.payload is None) == (self.joints is None):
            raise ValueError("give exactly one of 'payload' or 'joints'")
        if self.joints is not None and self.outer_boom_angle_deg is not None:
            raise ValueError("outer_boom_angle_deg goes with 'payload' (the joints fix the "
                             "outer boom already)")
        return self


SLEW_WORDS = ("shortest", "positive", "negative")


def _slew_value(value: Any) -> Any:
    """task.slew: one of SLEW_WORDS or a finite number of degrees (not a boolean)."""
    if isinstance(value, str) and value.strip().lower() in SLEW_WORDS:
        return value.strip().lower()
    if isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value):
        return float(value)
    raise ValueError("expected shortest, positive, negative, or the goal's slew angle in "
                     "degrees (a number, e.g. 200 or -160)")


Slew = Annotated[str | float, BeforeValidator(_slew_value)]


class Task(Strict):
    start: Pose
    goal: Pose
    slew: Slew = Field(
        "shortest", description="which way the column turns to a payload goal: shortest "
        "(at most 180 deg either way), positive (counter-clockwise seen from above, theta1 "
        "increasing), negative, or the goal's slew angle theta1 in degrees (within 1 deg of "
        "the goal's bearing plus a multiple of 360), all within the crane's limits.slew_range_deg")
    horizon: Pos = Field(5.0, description="s; auto: kbplan solve plans the shortest horizon "
                         "(to dt) whose plan verifies")
    dt: Pos = Field(0.1, description="s")
    integrator: Literal["euler", "rk4"] = "euler"
    substeps: Count(ge=1, le=20) = Field(
        1, description="integrator steps per planning interval dt (1: the paper's one step)")
    hold: Literal["zoh", "foh"] = Field(
        "zoh", description="controls between samples: zoh (held, the paper's) or foh (linear "
        "from node to node; the forces become states and their rates the decisions)")
    coordinates: Literal["full", "reduced"] = Field(
        "full", description="the planner's crane state: full (q, q'), 20, on the Baumgarte "
        "ODE (the paper's), or reduced (the independent coordinates theta1, theta2, theta3, "
        "d4, phi1, phi2 and their rates, 12) on the exact constrained dynamics, the cylinder "
        "coordinates in closed form from the loop closures; ipopt then needs formulation: "
        "baumgarte")
    outer_boom_angle_deg: BoomAngle = Field(
        0.0, description="inverse-kinematics rule: the outer boom's absolute angle at rest, "
        "for start and goal unless a pose gives its own")
    goal_tolerance: Pos = Field(0.02, description="m: the largest terminal payload error of a "
                                "solved plan")
    final_sway_deg: Pos = Field(1.0, description="deg: the largest sway at the end of a solved "
                                "plan")
    goal_constraint: bool = Field(
        False, description="the goal as a constraint: the payload at the goal and the crane at "
        "rest (sway angles and independent rates zero) at the end, by an augmented Lagrangian "
        "(DDP) or as equalities (Ipopt), whatever the weights")

    @property
    def N(self) -> int:
        return int(round(self.horizon / self.dt))
