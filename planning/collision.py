"""Collision checking with coal (through Pinocchio's geometry model).

The world: the arm's links, lamp and camera (from :class:`planning.robot.ArmModel`) against
the scene: an octree of the perceived clouds (non-target objects and the target surface),
plus static boxes from config (table slab, walls, mobile base). Self-collision: the
non-adjacent pairs of the arm model. Hovering at the standoff is not contact: the octree
cells are ``resolution_m`` cubes centred on the points, so a surface is thickened by half a
cell, less than the standoff.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planning.robot import ArmModel


@dataclass(frozen=True)
class Box:
    """A static obstacle: a box of ``size_m`` (x, y, z) with its centre pose in the base frame."""

    name: str
    size_m: tuple[float, float, float]
    T_base_box: NDArray[np.float64]


class CollisionWorld:
    """Validity of arm configurations against a fixed scene."""

    def __init__(
        self,
        arm: ArmModel,
        boxes: Sequence[Box] = (),
        cloud: NDArray[np.float64] | None = None,
        resolution_m: float = 0.01,
        ignore_camera_vs_cloud: bool = False,
    ):
        import coal
        import pinocchio as pin

        self.arm = arm
        g = pin.GeometryModel()
        for obj in arm.geom.geometryObjects:
            g.addGeometryObject(obj)
        for pair in arm.geom.collisionPairs:
            g.addCollisionPair(pin.CollisionPair(pair.first, pair.second))
        n_robot = g.ngeoms
        scene: list[int] = []
        for b in boxes:
            t = np.asarray(b.T_base_box, np.float64)
            place = pin.SE3(t[:3, :3].copy(), t[:3, 3].copy())
            scene.append(
                g.addGeometryObject(pin.GeometryObject(b.name, 0, place, coal.Box(*b.size_m)))
            )
        self.boxes = list(boxes)
        self.cloud = None if cloud is None else np.asarray(cloud, np.float64)
        self._cloud_tree: Any = None  # a scipy cKDTree, built on first use (no stubs)
        self.has_cloud = cloud is not None and len(cloud) > 0
        if self.has_cloud:
            octree = coal.makeOctree(np.ascontiguousarray(cloud, np.float64), resolution_m)
            scene.append(
                g.addGeometryObject(pin.GeometryObject("cloud", 0, pin.SE3.Identity(), octree))
            )
        names = [o.name for o in g.geometryObjects]
        for i in range(n_robot):
            for j in scene:
                if ignore_camera_vs_cloud and names[i] == "camera" and names[j] == "cloud":
                    continue
                g.addCollisionPair(pin.CollisionPair(i, j))
        self.geom = g
        self.geom_data = pin.GeometryData(g)
        self.names = names

    def in_collision(self, q: NDArray[np.float64]) -> bool:
        import pinocchio as pin

        return bool(
            pin.computeCollisions(
                self.arm.model,
                self.arm.data,
                self.geom,
                self.geom_data,
                np.asarray(q, np.float64),
                True,
            )
        )

    def colliding_pair(self, q: NDArray[np.float64]) -> tuple[str, str] | None:
        """The first colliding pair's names, for error messages."""
        import pinocchio as pin

        pin.computeCollisions(
            self.arm.model,
            self.arm.data,
            self.geom,
            self.geom_data,
            np.asarray(q, np.float64),
            False,
        )
        for k, res in enumerate(self.geom_data.collisionResults):
            if res.isCollision():
                p = self.geom.collisionPairs[k]
                return self.names[p.first], self.names[p.second]
        return None

    def segment_free(
        self, qa: NDArray[np.float64], qb: NDArray[np.float64], max_step_rad: float = 0.01
    ) -> bool:
        """True when the straight joint-space segment qa -> qb is free at every step."""
        n = max(2, int(np.ceil(np.abs(qb - qa).max() / max_step_rad)) + 1)
        for s in np.linspace(0.0, 1.0, n):
            if self.in_collision(qa + s * (qb - qa)):
                return False
        return True

    def point_clearance(self, p: NDArray[np.float64]) -> float:
        """Distance (m) from a point to the nearest scene point or box (inf with no scene)."""
        best = np.inf
        if self.has_cloud:
            if self._cloud_tree is None:
                from scipy.spatial import cKDTree

                self._cloud_tree = cKDTree(self.cloud)
            best = float(self._cloud_tree.query(p)[0])
        for b in self.boxes:
            t = np.asarray(b.T_base_box, np.float64)
            local = t[:3, :3].T @ (np.asarray(p, np.float64) - t[:3, 3])
            out = np.maximum(np.abs(local) - np.asarray(b.size_m) / 2, 0.0)
            best = min(best, float(np.linalg.norm(out)))
        return best
