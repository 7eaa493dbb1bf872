"""ROS-free core of deepgrasp_ros: numpy / torch / opencv / pinocchio only. No rclpy import anywhere below here.

The public API (DESIGN.md section 4) is re-exported here lazily, so that `import deepgrasp_ros.core` stays cheap and
importing one concept does not pull in torch or pinocchio.
"""
from __future__ import annotations

import importlib

# public name -> module (inside deepgrasp_ros.core) that defines it
_EXPORTS = {
    'GraspRectangle': 'rectangles',
    'rectangle_corners': 'rectangles',
    'rectangle_params': 'rectangles',
    'rectangle_iou': 'rectangles',
    'rectangle_metric': 'rectangles',
    'point_metric': 'rectangles',
    'angles_equal': 'rectangles',
    'angle_difference': 'rectangles',
    'CornellSample': 'cornell',
    'load_cornell_image': 'cornell',
    'CameraIntrinsics': 'rgbd',
    'CornellDataset': 'cornell',
    'iterate_dataset': 'cornell',
    'list_image_numbers': 'cornell',
    'load_background': 'cornell',
    'load_object_ids': 'cornell',
    'image_folds': 'splits',
    'object_folds': 'splits',
    'surface_normals': 'rgbd',
    'rgb_to_yuv': 'rgbd',
    'backproject': 'rgbd',
    'depth_from_16uc1': 'rgbd',
    'depth_from_32fc1': 'rgbd',
    'GraspPose': 'grasp_pose',
    'segment_objects': 'segmentation',
    'SegmentationResult': 'segmentation',
    'BackgroundModel': 'segmentation',
    'GraspPoseError': 'grasp_pose',
    'solve_rigid_transform': 'calibration',
    'tool_rotation_from_grasp': 'gripper_frames',
    'grasp_pose_from_rectangle': 'grasp_pose',
    'RobotModel': 'kinematics',
    'IKResult': 'kinematics',
    'load_robot': 'kinematics',
    'FeatureBatch': 'features',
    'prepare_frame': 'features',
    'extract_features': 'features',
    'load_profile': 'candidates',
    'evaluate_detection': 'detection_metrics',
    'evaluate_detection_modes': 'detection_metrics',
    'ControlDetector': 'detection_metrics',
    'detection_table': 'detection_metrics',
    'load_model': 'networks',
    'save_model': 'networks',
    'TwoStageModel': 'networks',
    'GraspNetwork': 'networks',
    'Preprocessor': 'preprocessing',
    'GraspDetector': 'detector',
    'load_detector': 'detector',
}


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    value = getattr(importlib.import_module(f'{__name__}.{module}'), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(list(globals()) + list(_EXPORTS))


__all__ = list(_EXPORTS)
