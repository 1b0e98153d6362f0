"""The scenario's obstacles: spheres, boxes, cylinders, half-spaces, the ground, their motion."""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import Field, model_validator

from kbplan.crane.params import NonNeg, Pos, Real
from kbplan.ocp.schema.base import Strict, Vec3

PartName = Literal["column", "inner_boom", "outer_boom", "inner_cylinder", "outer_cylinder",
                   "cable", "payload"]
PART_NAMES: tuple[str, ...] = PartName.__args__  # type: ignore[attr-defined]


class Waypoint(Strict):
    t: NonNeg = Field(description="s from the start of the motion")
    at: Vec3 = Field(description="where the obstacle's anchor (centre, point) is then, m")


class _Obstacle(Strict):
    """Fields every obstacle has: a name, the parts it is kept from, avoided or only reported,
    and an optional motion of its anchor (constant velocity, or a piecewise-linear path)."""

    name: str | None = None
    parts: list[PartName] | None = Field(
        None, description="crane parts kept d_safe away (default: obstacles.parts)")
    avoid: bool | None = Field(None, description="false: only reported (default: "
                               "obstacles.avoid)")
    velocity: Vec3 | None = Field(None, description="m/s, from the anchor at t = 0")
    path: list[Waypoint] | None = Field(
        None, description="piecewise-linear anchor path (held before the first and after the "
        "last time)")

    @model_validator(mode="after")
    def _motion(self) -> _Obstacle:
        if self.velocity is not None and self.path is not None:
            raise ValueError("give at most one of 'velocity' or 'path'")
        if self.path is not None:
            if len(self.path) < 2:
                raise ValueError("a path needs at least 2 waypoints")
            ts = [w.t for w in self.path]
            if any(b <= a for a, b in zip(ts, ts[1:], strict=False)):
                raise ValueError(f"path times must increase (got {ts})")
        return self


class Sphere(_Obstacle):
    center: Vec3
    radius: Pos


class Box(_Obstacle):
    center: Vec3
    size: tuple[Pos, Pos, Pos] = Field(description="full side lengths (x, y, z) before the yaw, m")
    yaw_deg: Real = Field(0.0, description="rotation about the vertical axis, deg")


class Cylinder(_Obstacle):
    center: Vec3 = Field(description="a point on the vertical axis at mid-height, m")
    radius: Pos
    height: Pos


class HalfSpace(_Obstacle):
    point: Vec3 = Field(description="a point on the boundary plane, m")
    normal: Vec3 = Field(description="points out of the solid, into free space")

    @model_validator(mode="after")
    def _normal(self) -> HalfSpace:
        if math.hypot(*self.normal) < 1e-9:
            raise ValueError("normal must not be zero")
        return self


class Ground(Strict):
    z: Real = Field(0.0, description="height of the ground plane, m")
    avoid: bool = True
    parts: list[PartName] | None = Field(
        None, description="default: every part but the column, which stands on the ground")


class Obstacles(Strict):
    d_safe: NonNeg = Field(0.1, description="required clearance of every kept part from every "
                           "avoided obstacle, m")
    plan_margin: NonNeg = Field(
        0.005, description="m added to d_safe in the planner's rows only: the clearance may "
        "dip between the instants the planner constrains (nodes and mid-steps); the verified "
        "clearance must still be >= d_safe")
    avoid: bool = Field(True, description="default of every obstacle's avoid: false reports "
                        "the obstacles only (the paper's comparison run without obstacle terms)")
    parts: list[PartName] | None = Field(
        None, description="default parts every obstacle is kept from (default: all)")
    ground: Ground | None = Field(default_factory=Ground,
                                  description="the ground plane; null: none")
    spheres: list[Sphere] = Field(default_factory=list)
    boxes: list[Box] = Field(default_factory=list)
    cylinders: list[Cylinder] = Field(default_factory=list)
    half_spaces: list[HalfSpace] = Field(default_factory=list)

    @model_validator(mode="before")
    @classmethod
    def _old_keys(cls, data: Any) -> Any:
        if isinstance(data, dict) and "cable_points" in data:
            data = dict(data)
            n = data.pop("cable_points")
            if n not in (0, None):
                raise ValueError(
                    f"obstacles.cable_points ({n!r}) was replaced by parts: the cable is a "
                    "capsule now; write 'parts: [payload, cable]' on the obstacles (or "
                    "obstacles.parts) to keep the cable clear")
        return data
