"""Projective geometry: cameras, rotations and similarity alignment."""

from ggpt.geometry.align import Sim3, apply_sim3, robust_sim3, umeyama
from ggpt.geometry.camera import (
    depth_to_world,
    invert_extrinsics,
    pixel_grid,
    project,
    relative_pose,
    scale_intrinsics,
    transform_points,
    unproject,
    world_to_camera,
)
from ggpt.geometry.rotation import angle_between, axis_angle_to_matrix, matrix_to_axis_angle, matrix_to_quaternion, quaternion_to_matrix, rotation_angle

__all__ = [
    "Sim3", "apply_sim3", "robust_sim3", "umeyama",
    "depth_to_world", "invert_extrinsics", "pixel_grid", "project", "relative_pose", "scale_intrinsics",
    "transform_points", "unproject", "world_to_camera",
    "angle_between", "axis_angle_to_matrix", "matrix_to_axis_angle", "matrix_to_quaternion",
    "quaternion_to_matrix", "rotation_angle",
]
