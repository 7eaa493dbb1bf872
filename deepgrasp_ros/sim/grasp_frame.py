"""From an image grasp rectangle to a 3D parallel-jaw grasp frame in the simulated world.

This is the one interpretation of a rectangle that the oracle judges and the physics gripper executes, so that a
label means exactly what is executed. It is the pipeline's own conversion, `core.grasp_pose.grasp_pose_from_rectangle`
(approach against the surface normal, grasp point at the first surface of the central third, closing direction imaged
along p1->p2, opening and plate length in the grasp plane), moved from the camera optical frame into the world.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from deepgrasp_ros.core.grasp_pose import GraspPoseError, grasp_pose_from_rectangle
from deepgrasp_ros.sim.camera import transform_points

# Normal fit radius. Deliberately smaller than core.grasp_pose's 1.5 cm default: the simulated objects are a few
# cm across, and a wider fit mixes in the object's sides and the table, tilting the approach.
NORMAL_RADIUS_M = 0.008


@dataclass
class GraspFrame:
    position: np.ndarray      # (3,) world, the surface point at the rectangle centre
    rotation: np.ndarray      # (3, 3) world, columns: approach x, closing y, plate z
    width_m: float            # opening asked for by the rectangle
    plate_m: float            # plate length
    depth_m: float            # camera depth at the centre

    @property
    def approach(self) -> np.ndarray:
        return self.rotation[:, 0]

    @property
    def closing(self) -> np.ndarray:
        return self.rotation[:, 1]

    @property
    def plate(self) -> np.ndarray:
        return self.rotation[:, 2]


def grasp_frame_from_rectangle(corners, depth: np.ndarray, intrinsics, world_T_camera: np.ndarray
                               ) -> GraspFrame | None:
    """The 3D grasp a rectangle stands for, in world coordinates; None where core.grasp_pose refuses it."""
    try:
        pose = grasp_pose_from_rectangle(corners, depth, intrinsics, normal_radius_m=NORMAL_RADIUS_M)
    except GraspPoseError:
        return None
    rotation = world_T_camera[:3, :3] @ pose.rotation
    position = transform_points(world_T_camera, pose.position[None])[0]
    return GraspFrame(position=position, rotation=rotation, width_m=float(pose.width_m),
                      plate_m=float(pose.height_m), depth_m=float(pose.position[2]))
