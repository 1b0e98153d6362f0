"""The scenario schema (pydantic): one module per block of a scenario file (docs/scenario.md).
``kbplan.ocp.scenario`` loads and validates a file into :class:`Scenario`."""

from kbplan.ocp.schema.base import Range, Strict, Vec3
from kbplan.ocp.schema.obstacles import (
    PART_NAMES,
    Box,
    Cylinder,
    Ground,
    HalfSpace,
    Obstacles,
    PartName,
    Sphere,
    Waypoint,
)
from kbplan.ocp.schema.scenario import Scenario
from kbplan.ocp.schema.settings import (
    Barrier,
    Baumgarte,
    Bounds,
    DDPSettings,
    IpoptSettings,
    Margins,
    Robust,
    Solver,
    VerifyCase,
    Weights,
)
from kbplan.ocp.schema.task import SLEW_WORDS, CraneRef, Joints, Pose, Task

__all__ = ["PART_NAMES", "SLEW_WORDS", "Barrier", "Baumgarte", "Bounds", "Box", "CraneRef",
           "Cylinder", "DDPSettings", "Ground", "HalfSpace", "IpoptSettings", "Joints",
           "Margins", "Obstacles", "PartName", "Pose", "Range", "Robust", "Scenario", "Solver",
           "Sphere", "Strict", "Task", "Vec3", "VerifyCase", "Waypoint", "Weights"]
