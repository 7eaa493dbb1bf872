"""`deepgrasp demo`: the paper's robotic experiment on the simulated world, learned detector against the control.

Per trial (the paper's "Robotic Experiments"): a new scene with one object in the workspace, a
background frame of the empty table, depth segmentation, the detection (the shipped model, the robot profile's
search space), the grasp pose, and the executed grasp (pre-grasp 10 cm back, hand-camera servoing on Baxter, advance
14 cm, close, lift 30 cm, hold 1 s) by the fake robot in physics. The control baseline (a fixed-size rectangle at the
object's centroid, plates along its principal axis) runs on the same scene from the same saved physics state.

As in the paper, only scenes with at least one viable grasp count: a scene whose object no oracle grasp can lift
with this gripper setting (the paper's "not graspable even when given a hand-chosen grasp") is redrawn and counted
as skipped. The paper's Baxter missed poses by up to 2 cm; the fake Baxter gets a random lateral arm error of up to
`--arm-error` (default 2 cm; the PR2 0.5 cm, "precise to within 0.5 cm"), which its visual servoing must remove.

By default the pipeline runs in-process, calling the same core functions as the nodes (segmentation, detector,
grasp pose, grasp sequence) and the fake robot's physics class, with physics as fast as the CPU allows. With
`--graph` the learned grasps go through the ROS 2 node suite instead (fake camera -> segmentation -> detection ->
grasp pose -> executor -> fake robot over loopback DDS, physics in real time), the node classes `deepgrasp run` uses.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from deepgrasp_ros.commands.common_options import add_grasp_check_option, grasp_check_choice
from deepgrasp_ros.errors import InputError
from deepgrasp_ros.evaluation.significance import paired_comparison

# The paper's numbers (Tables V and VI, and the control experiment in "Robotic Experiments").
PAPER_SUCCESS = {'baxter': 0.84, 'baxter_wide': 0.84, 'baxter_thin': 0.84, 'pr2': 0.89,
                 'control': 0.31}
# per object category: the paper's Table V (Baxter) and Table VI (PR2) averages
PAPER_CATEGORY_SUCCESS = {
    'baxter': {'kitchen_tools': 1.00, 'lab_tools': 0.90, 'containers': 0.75, 'toys': 0.72, 'others': 0.85},
    'pr2': {'kitchen_tools': 1.00, 'lab_tools': 0.95, 'containers': 0.83, 'toys': 0.72, 'others': 0.95},
}
ARM_ERROR_DEFAULT = {'baxter': 0.02, 'pr2': 0.005}


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        'demo', help='the robotic grasping experiment on the simulated world (learned detector vs. control)',
        description='Runs N grasp trials on the simulated table: each trial detects a grasp with the model, '
                    'converts it to a pose, and executes the paper\'s sequence with the fake robot in physics; the '
                    'control baseline (fixed-size rectangle at the object centroid along its principal axis) runs '
                    'on the same scenes. Prints one line per trial and a success table per object category.')
    parser.add_argument('--robot', default='baxter_wide',
                        help='robot profile: baxter_wide | baxter_thin | pr2, or baxter: the gripper setting '
                             'chosen per object as the paper did (wide where the object\'s graspable parts are 4-8 '
                             'cm, thin below)')
    parser.add_argument('--trials', type=int, default=10, help='number of counted trials (default 10)')
    parser.add_argument('--objects', default='test', choices=['train', 'test', 'all'],
                        help='object split: test = the reserved objects never used in training (default)')
    parser.add_argument('--object-set', default='household', choices=['household', 'blobs'],
                        help='household (the paper\'s kinds of objects at real sizes) or blobs (random shapes)')
    parser.add_argument('--model', default='default', help="model directory, or 'default' for the shipped model")
    parser.add_argument('--mode', default='cascade', help='detector mode: cascade | exhaustive | single_small | '
                        'single_large | chance (chance needs no model)')
    parser.add_argument('--seed', type=int, default=0, help='seed of the scenes and arm errors (default 0)')
    parser.add_argument('--arm-error', type=float, default=None,
                        help='largest lateral arm position error in metres (default: Baxter 0.02, PR2 0.005)')
    parser.add_argument('--no-baseline', action='store_true', help='skip the control baseline')
    add_grasp_check_option(parser, 'as the robot\'s search profile says (on for the robot profiles)')
    parser.add_argument('--max-scene-attempts', type=int, default=None,
                        help='give up after this many scenes (default 4 x trials)')
    parser.add_argument('--graph', action='store_true',
                        help='run the learned grasps through the ROS 2 node graph (fake camera -> segmentation -> '
                             'detection -> grasp pose -> executor -> fake robot, loopback DDS, real-time physics) '
                             'instead of calling the same core functions in-process; the control baseline still '
                             'runs in-process on the same scene')
    parser.add_argument('--json', metavar='PATH', help='write the results as JSON to PATH')
    parser.set_defaults(func=run)


# ---------------------------------------------------------------------------------------------- trial pieces
@dataclass
class Attempt:
    """One method's grasp on one scene."""

    method: str
    score: float | None = None
    rectangle: list | None = None
    ik_ok: bool | None = None
    servo_error_mm: float | None = None
    lifted: bool = False
    stage: str = ''
    reason: str = ''
    detect_ms: float | None = None
    grasp_check: dict | None = None     # the depth-only check's report (checked, passed, rejected), if it ran

    def line(self) -> str:
        parts = [f'score {self.score:+.2f}' if self.score is not None else 'score   -  ']
        if self.grasp_check is not None:
            check = self.grasp_check
            parts.append(f'check {"ok" if check["passed"] else "none ok"} after {check["checked"]}')
        parts.append('IK ok' if self.ik_ok else ('IK FAIL' if self.ik_ok is False else 'IK -'))
        parts.append(f'servo {self.servo_error_mm:4.1f} mm' if self.servo_error_mm is not None else 'servo   -   ')
        parts.append('LIFTED' if self.lifted else f'failed ({self.stage}: {self.reason})')
        return ', '.join(parts)


@dataclass
class TrialRecord:
    index: int
    scene_seed: int
    object_id: int
    object_name: str
    category: str
    arm_error_m: list
    setting: str = ''
    attempts: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {'trial': self.index, 'scene_seed': self.scene_seed, 'object_id': self.object_id,
                'object': self.object_name, 'category': self.category, 'setting': self.setting,
                'arm_error_m': self.arm_error_m,
                **{name: vars(attempt) for name, attempt in self.attempts.items()}}


# `--robot baxter`: the gripper setting chosen per object, as the paper did (wide where the object's graspable parts
# are 4-8 cm across, thin below): the first of these settings with an oracle grasp that lifts the object
PER_OBJECT_SETTINGS = {'baxter': ('baxter_wide', 'baxter_thin')}


@dataclass
class Setup:
    """What one gripper setting needs: its robot profile, grasp sequence, detector and search profile."""

    profile: object
    sequence: object
    detector: object
    search: object


class DemoRunner:
    """Everything one demo run shares: the world, the robot, and per gripper setting the detector and sequence."""

    def __init__(self, robot_profile: str, objects: str, model: str, mode: str, seed: int,
                 arm_error_m: float | None, grasp_check: bool | None = None, object_set: str = 'household'):
        from deepgrasp_ros.core.detection.candidates import load_profile
        from deepgrasp_ros.core.execution.grasp_sequence import GraspSequence
        from deepgrasp_ros.core.execution.kinematics import home_configuration, load_robot
        from deepgrasp_ros.core.execution.robot_profiles import load_robot_profile
        from deepgrasp_ros.sim.robot_sim import base_pose_for_world
        from deepgrasp_ros.sim.world import SimWorld

        self.name = robot_profile
        names = PER_OBJECT_SETTINGS.get(robot_profile, (robot_profile,))
        profiles = [load_robot_profile(name) for name in names]
        self.robot = load_robot(profiles[0].robot)
        self.home = home_configuration(self.robot)
        self.world_T_base = base_pose_for_world(self.robot)
        self.base_T_world = np.linalg.inv(self.world_T_base)
        self.arm_error_m = ARM_ERROR_DEFAULT[profiles[0].robot] if arm_error_m is None else float(arm_error_m)
        if not (0.0 <= self.arm_error_m <= 0.05):
            raise InputError(f'--arm-error must be between 0 and 0.05 m, got {self.arm_error_m}')
        self.grasp_check = grasp_check
        self.setups = {profile.name: Setup(profile, GraspSequence(self.robot, profile),
                                           self._load_detector(profile, model, mode),
                                           load_profile(profile.detection_profile)) for profile in profiles}
        self.setup = self.setups[names[0]]
        self.world = SimWorld(seed=seed, objects=objects, n_objects=1, object_set=object_set)
        self.rng = np.random.default_rng([seed, 8])

    @property
    def profile(self):
        return self.setup.profile

    @property
    def detector(self):
        return self.setup.detector

    @property
    def sequence(self):
        return self.setup.sequence

    def control_size(self, frame, mask) -> tuple[float, float]:
        """The control rectangle: the profile's widest opening and middle plate length (a fixed size, as in the
        paper), as the profile applies at the object's depth (the learned detector's search does the same)."""
        from deepgrasp_ros.core.detection.candidates import for_object_depth
        search = for_object_depth(self.setup.search, frame.depth, mask, float(frame.intrinsics.fx))
        return float(max(search.widths_px)), float(np.median(search.heights_px))

    def _load_detector(self, profile, model: str, mode: str):
        from deepgrasp_ros.core.detection.detector import GraspDetector, load_detector
        from deepgrasp_ros.resources import resolve_model_dir
        if mode == 'chance':
            return GraspDetector(None, profile=profile.detection_profile, mode='chance',
                                 grasp_check=self.grasp_check, gripper=profile.gripper_geometry())
        model_dir = resolve_model_dir(model)
        if not (Path(model_dir) / 'manifest.json').is_file():
            raise InputError(f'no trained model at {model_dir} (manifest.json missing): train one with '
                             f'`deepgrasp train --data DIR --out MODEL_DIR` and pass --model MODEL_DIR, or use '
                             f'--mode chance')
        return load_detector(model_dir, profile=profile.detection_profile, mode=mode,
                             grasp_check=self.grasp_check, gripper=profile.gripper_geometry())

    # ------------------------------------------------------------------ scenes
    def graspable(self, frame, profile=None) -> bool:
        """At least one oracle grasp of this gripper setting lifts the object (physics from a saved state)."""
        setting = (profile or self.profile).gripper_setting
        labels = [label for label in self.world.labels_for_frame(frame, spec=setting) if label.positive]
        for label in labels[:3]:
            if self.world.execute_rectangle(frame, label.corners, setting).success:
                return True
        return False

    def new_scene(self):
        """(frame, background, object mask) of a fresh scene, or None if no gripper setting can lift its object;
        with several settings (--robot baxter) the first that can is used for both methods."""
        self.world.new_scene()
        frame = self.world.render()
        for setup in self.setups.values():
            if self.graspable(frame, setup.profile):
                self.setup = setup
                return self.segment(frame, self.world.render_background())
        return None

    @staticmethod
    def segment(frame, background):
        from deepgrasp_ros.core.perception.segmentation import segment_objects
        segmentation = segment_objects(frame.color, frame.depth, frame.intrinsics, background.color,
                                       background.depth)
        if segmentation.count == 0:
            return None
        return frame, background, segmentation.labels == 1

    # ------------------------------------------------------------------ one method on one scene
    def attempt(self, method: str, frame, background, mask, arm_error) -> Attempt:
        from deepgrasp_ros.core.geometry.grasp_pose import grasp_pose_from_rectangle
        from deepgrasp_ros.core.execution.grasp_sequence import GraspTarget
        from deepgrasp_ros.core.geometry.transforms import transform_points
        from deepgrasp_ros.sim.robot_sim import RobotSim

        result = Attempt(method)
        try:
            if method == 'learned':
                start = time.perf_counter()
                detection = self.detector.detect(frame.color, frame.depth, mask=mask, intrinsics=frame.intrinsics,
                                                 top_k=5)
                result.detect_ms = round((time.perf_counter() - start) * 1e3, 1)
                result.grasp_check = detection.extra.get('check')
                candidates = list(zip(detection.rectangles, [float(s) for s in detection.scores]))
            else:
                from deepgrasp_ros.core.detection.metrics import control_rectangle
                candidates = [(control_rectangle(mask, *self.control_size(frame, mask)), None)]
        except InputError as error:
            result.stage, result.reason = 'detection', str(error)
            return result
        pose = None
        for corners, score in candidates:  # the best rectangle that gives a pose (as the detection node does)
            try:
                pose = grasp_pose_from_rectangle(corners, frame.depth, frame.intrinsics)
            except InputError as error:
                result.reason = str(error)
                continue
            result.score, result.rectangle = score, np.round(corners, 1).tolist()
            break
        if pose is None:
            result.stage = 'grasp_pose'
            return result
        base_T_camera = self.base_T_world @ frame.world_T_camera   # the sim's exact extrinsic
        base_pose = pose.transformed(base_T_camera, self.robot.base_frame)
        from deepgrasp_ros.core.execution.servoing import object_points_for_servo
        points = transform_points(base_T_camera, object_points_for_servo(mask, frame.depth, frame.intrinsics))
        target = GraspTarget(base_pose.position, base_pose.rotation, object_points=points,
                             object_rgb=frame.color[mask].mean(axis=0))
        sim = RobotSim(self.world, self.robot, self.profile, self.world_T_base, self.home,
                       position_error_m=arm_error, plate_length_m=self.profile.finger_width_m)
        try:
            outcome = self.sequence.run(target, sim)
        finally:
            closing = sim.closing_tool_position
            sim.remove()
        result.ik_ok, result.lifted = outcome.ik_ok, bool(outcome.success)
        result.stage, result.reason = ('done', 'lifted and held') if outcome.success else (outcome.stage,
                                                                                           outcome.reason)
        if closing is not None and outcome.plan is not None:
            approach = outcome.plan.grasp_rotation[:, 0]
            offset = closing - outcome.plan.final
            if outcome.servo is not None:   # servoing moved the whole approach line: measure against the grasp
                result.servo_error_mm = round(1e3 * float(np.linalg.norm(offset - offset.dot(approach) * approach)),
                                              2)
        return result

    def trial(self, index: int, methods: list[str], graph: 'GraphDemo | None' = None) -> TrialRecord | None:
        if graph is not None:
            frame = graph.new_scene()
            if frame is None:
                return None
            scene = self.segment(frame, self.world.render_background()) if 'control' in methods else (frame, None,
                                                                                                      None)
        else:
            scene = self.new_scene()
        if scene is None:
            return None
        frame, background, mask = scene
        placed = self.world.objects[0]
        angle = self.rng.uniform(-math.pi, math.pi)
        magnitude = self.rng.uniform(0.0, self.arm_error_m)
        arm_error = np.array([magnitude * math.cos(angle), magnitude * math.sin(angle), 0.0])
        record = TrialRecord(index, int(frame.scene_seed), int(placed.spec.object_id), placed.spec.name,
                             placed.category, np.round(arm_error, 4).tolist(), setting=self.profile.name)
        if graph is not None:
            record.attempts['learned'] = graph.learned_attempt(arm_error)
            if 'control' in methods:
                with graph.lock:   # in-process, the fake robot's gripper parked out of the way meanwhile
                    client = self.world.client
                    client.restoreState(graph.state)
                    client.removeState(graph.state)
                    graph.fake_robot.reset_scene()
                    parked = graph.fake_robot.sim.gripper
                    parked.set_pose(np.array([0.0, 0.0, 3.0]), np.eye(3))
                    record.attempts['control'] = self.attempt('control', frame, background, mask, arm_error)
                    graph.fake_robot.reset_scene()
            return record
        client = self.world.client
        state = client.saveState()
        try:
            for method in methods:
                client.restoreState(state)
                record.attempts[method] = self.attempt(method, frame, background, mask, arm_error)
        finally:
            client.restoreState(state)
            client.removeState(state)
        return record


# ---------------------------------------------------------------------------------------------- the node graph
class GraphDemo:
    """The learned grasps through the node suite in this process (namespace `deepgrasp`, loopback DDS).

    The fake camera and the fake robot share the runner's SimWorld (the robot grasps what the camera sees); the
    camera stays where it was mounted for the first scene, so the background captured of the empty table stays
    valid and the executor gets the sim's exact camera-to-base extrinsic (as `deepgrasp calibrate` would give).
    pybullet is not thread-safe: the demo holds the world's lock (shared with the two nodes) whenever it uses it.
    """

    NAMESPACE = 'deepgrasp'

    def __init__(self, runner: 'DemoRunner', model: str, mode: str):
        import threading

        import rclpy
        from rclpy.executors import MultiThreadedExecutor

        from deepgrasp_ros.nodes import parameters
        from deepgrasp_ros.nodes.fake_robot import world_lock
        from deepgrasp_ros.nodes.suite import build_suite
        from deepgrasp_ros.ros_env import apply_loopback_environment

        apply_loopback_environment()
        self.runner = runner
        world = runner.world
        world.new_scene()                      # the first scene fixes the camera pose (it stays mounted there)
        self.lock = world_lock(world)
        from deepgrasp_ros.sim.robot_sim import sim_base_T_camera
        base_T_camera = sim_base_T_camera(runner.robot, world.world_T_camera)
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        robot = runner.profile.name
        overrides = {
            'fake_camera': {'start_empty': True},
            'detection': {'model': str(model), 'mode': mode, 'grasp_check': 'on' if runner.detector.grasp_check
                          else 'off'},
            # a busy CPU can take seconds from frame to execution and slows the real-time physics: the sim scene
            # does not move meanwhile, so the demo waits longer than a live robot would
            'executor': {'base_T_camera': [float(v) for v in base_T_camera.reshape(-1)], 'max_pose_age': 120.0,
                         'trajectory_timeout': 120.0, 'gripper_timeout': 30.0, 'hand_image_max_age': 15.0},
        }
        from deepgrasp_ros.nodes.fake_camera import FakeCameraNode
        from deepgrasp_ros.nodes.fake_robot import FakeRobotNode
        kwargs = {'namespace': self.NAMESPACE, 'context': self.context}
        self.camera = FakeCameraNode(world=world, parameter_overrides=parameters.parameter_overrides(
            {'source': 'sim', **overrides['fake_camera']}), **kwargs)
        self.fake_robot = FakeRobotNode(world=world, parameter_overrides=parameters.parameter_overrides(
            {'robot': robot}), **kwargs)
        self.nodes = [self.camera, self.fake_robot] + build_suite(
            robot, 'sim', self.NAMESPACE, roles=['segmentation', 'detection', 'grasp_pose', 'executor'],
            overrides=overrides, context=self.context, log=lambda message: None)
        self.executor_node = next(n for n in self.nodes if n.get_name() == 'executor')
        self.client = rclpy.create_node('demo_client', namespace=self.NAMESPACE, context=self.context)
        self.executor = MultiThreadedExecutor(num_threads=8, context=self.context)
        for node in self.nodes + [self.client]:
            self.executor.add_node(node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()
        time.sleep(1.0)   # frames flowing before the background is captured
        ok, message = self.call('segmentation/capture_background', timeout_s=30.0)
        if not ok:
            self.close()
            raise InputError(f'demo --graph: the background capture failed: {message}')

    def call(self, service: str, timeout_s: float = 60.0) -> tuple[bool, str]:
        from std_srvs.srv import Trigger
        client = self.client.create_client(Trigger, service)
        try:
            if not client.wait_for_service(timeout_sec=20.0):
                return False, f'service {service} not available'
            future = client.call_async(Trigger.Request())
            deadline = time.monotonic() + timeout_s
            while not future.done() and time.monotonic() < deadline:
                time.sleep(0.02)
            if not future.done():
                return False, f'service {service} did not answer within {timeout_s:.0f} s'
            return bool(future.result().success), future.result().message
        finally:
            self.client.destroy_client(client)

    def new_scene(self):
        """Objects down (the fake camera's ~/next_scene), or None when the scene has no liftable grasp."""
        ok, message = self.call('fake_camera/next_scene')   # the camera node takes the world's lock itself
        if not ok:
            raise InputError(f'demo --graph: next_scene failed: {message}')
        with self.lock:
            frame = self.runner.world.render()
            if not self.runner.graspable(frame):
                return None
            self.fake_robot.reset_scene()
            self.state = self.runner.world.client.saveState()   # the control baseline starts from here too
        return frame

    def learned_attempt(self, arm_error) -> Attempt:
        from deepgrasp_ros.nodes import conversions
        result = Attempt('learned')
        self.fake_robot.sim.position_error = np.asarray(arm_error, dtype=float)
        # frames of the new scene are out (the detection has the segmentation node label the newest one)
        frames = self.camera.published
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and self.camera.published < frames + 5:
            time.sleep(0.05)
        start = time.perf_counter()
        ok, message = self.call('detection/detect_grasp')
        result.detect_ms = round((time.perf_counter() - start) * 1e3, 1)
        if not ok:
            result.stage, result.reason = 'detection', message
            return result
        detection = json.loads(message)
        result.score = float(detection['score'])
        result.rectangle = detection['rectangle']['corners']
        stamp = float(detection['stamp'])
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:   # the executor has the pose of this detection (latched topic)
            pose = self.executor_node._poses.get('pose')
            if pose is not None and abs(conversions.stamp_to_seconds(pose.header.stamp) - stamp) < 1e-6:
                break
            time.sleep(0.02)
        ok, message = self.call('executor/execute_grasp', timeout_s=180.0)
        summary = json.loads(message) if ok else None
        executed = self.executor_node.results[-1] if self.executor_node.results else None
        result.lifted = bool(ok)
        if executed is not None:
            result.ik_ok = executed.ik_ok
            if not ok:
                result.stage, result.reason = executed.stage, executed.reason
            closing = self.fake_robot.sim.closing_tool_position
            if closing is not None and executed.plan is not None and executed.servo is not None:
                approach = executed.plan.grasp_rotation[:, 0]
                offset = closing - executed.plan.final
                result.servo_error_mm = round(1e3 * float(np.linalg.norm(offset - offset.dot(approach) * approach)),
                                              2)
        elif not ok:
            result.stage, result.reason = 'executor', message
        if summary is not None:
            result.stage, result.reason = 'done', 'lifted and held'
        return result

    def close(self) -> None:
        import rclpy
        from deepgrasp_ros.nodes.spinning import stop_nodes

        stop_nodes(self.executor, self.nodes + [self.client], spin_thread=self.thread, timeout_s=10.0)
        rclpy.try_shutdown(context=self.context)


# ---------------------------------------------------------------------------------------------- reporting
def summarise(records: list[TrialRecord], method: str) -> dict:
    attempts = [r.attempts[method] for r in records if method in r.attempts]
    successes = sum(a.lifted for a in attempts)
    servo = [a.servo_error_mm for a in attempts if a.servo_error_mm is not None]
    return {'trials': len(attempts), 'successes': successes,
            'success_rate': successes / len(attempts) if attempts else 0.0,
            'ik_failures': sum(a.ik_ok is False for a in attempts),
            'median_servo_error_mm': float(np.median(servo)) if servo else None,
            'failure_stages': _count([a.stage for a in attempts if not a.lifted])}


def _count(values) -> dict:
    counts = {}
    for value in values:
        counts[value] = counts.get(value, 0) + 1
    return counts


def category_table(records: list[TrialRecord], methods: list[str]) -> dict:
    """Success rate per object category (the paper's Tables V and VI) and method."""
    table = {}
    for category in sorted({r.category for r in records}):
        rows = [r for r in records if r.category == category]
        table[category] = {'trials': len(rows), **{
            method: round(sum(r.attempts[method].lifted for r in rows if method in r.attempts) / len(rows), 3)
            for method in methods}}
    return table


def print_table(table: dict, methods: list[str], totals: dict, paper: dict) -> None:
    header = f'{"category":<14} {"trials":>6} ' + ' '.join(f'{m + " %":>10}' for m in methods) + f'{"paper %":>10}'
    print(header)
    print('-' * len(header))
    for category, row in table.items():
        reference = paper.get(category)
        print(f'{category:<14} {row["trials"]:>6} ' + ' '.join(f'{100 * row[m]:>10.0f}' for m in methods)
              + (f'{100 * reference:>10.0f}' if reference is not None else f'{"-":>10}'))
    print('-' * len(header))
    print(f'{"overall":<14} {totals[methods[0]]["trials"]:>6} '
          + ' '.join(f'{100 * totals[m]["success_rate"]:>10.0f}' for m in methods))


def run(args) -> int:
    from tqdm import tqdm
    if args.trials < 1:
        raise InputError(f'--trials must be at least 1, got {args.trials}')
    methods = ['learned'] + ([] if args.no_baseline else ['control'])
    if args.graph and args.robot in PER_OBJECT_SETTINGS:
        raise InputError(f'--graph runs one gripper setting; choose one of {", ".join(PER_OBJECT_SETTINGS[args.robot])}'
                         f' instead of --robot {args.robot}')
    runner = DemoRunner(args.robot, args.objects, args.model, args.mode, args.seed, args.arm_error,
                        grasp_check=grasp_check_choice(args.grasp_check), object_set=args.object_set)
    graph = GraphDemo(runner, args.model, args.mode) if args.graph else None
    max_attempts = args.max_scene_attempts or 4 * args.trials
    records: list[TrialRecord] = []
    skipped = 0
    start = time.perf_counter()
    print(f'deepgrasp demo: {runner.name} ({", ".join(s.profile.description for s in runner.setups.values())}), '
          f'objects {args.objects}, '
          f'detector {args.mode}{" + grasp check" if runner.detector.grasp_check else ""}, '
          f'arm error up to {100 * runner.arm_error_m:.1f} cm, '
          f'servoing {"on" if runner.profile.visual_servoing else "off"}, '
          f'{"node graph over loopback DDS" if graph else "in-process pipeline"}')
    try:
        with tqdm(total=args.trials, unit='trial', leave=False) as bar:
            for _ in range(max_attempts):
                if len(records) == args.trials:
                    break
                record = runner.trial(len(records) + 1, methods, graph)
                if record is None:
                    skipped += 1
                    continue
                records.append(record)
                bar.update(1)
                setting = f', {record.setting}' if len(runner.setups) > 1 else ''
                lines = [f'trial {record.index:>3}/{args.trials} {record.object_name} ({record.category}{setting})']
                lines += [f'    {m:<7} {record.attempts[m].line()}' for m in methods]
                tqdm.write('\n'.join(lines))
    finally:
        if graph is not None:
            graph.close()
        runner.world.close()
    if not records:
        raise InputError(f'no usable scene in {max_attempts} attempts (no object the gripper could lift)')
    totals = {m: summarise(records, m) for m in methods}
    table = category_table(records, methods)
    paper_categories = PAPER_CATEGORY_SUCCESS['pr2' if runner.profile.robot == 'pr2' else 'baxter']
    print()
    print_table(table, methods, totals, paper_categories)
    paper = PAPER_SUCCESS.get(runner.name)
    mcnemar = None
    if 'control' in totals:
        paired = paired_comparison([(r.attempts['learned'].lifted, r.attempts['control'].lifted) for r in records])
        mcnemar = {'learned_only': paired['only_first'], 'control_only': paired['only_second'],
                   'both': paired['both'], 'neither': paired['neither'], 'p_value': paired['p_value']}
    print(f'\nlearned {100 * totals["learned"]["success_rate"]:.0f}% of {len(records)} trials'
          + (f', control {100 * totals["control"]["success_rate"]:.0f}%' if 'control' in totals else '')
          + f' (paper: {100 * paper:.0f}% {runner.profile.robot}, control 31%); {skipped} ungraspable scene(s) '
          f'redrawn, {time.perf_counter() - start:.0f} s')
    if mcnemar is not None:
        print(f'paired on the same scenes: learned only {mcnemar["learned_only"]}, control only '
              f'{mcnemar["control_only"]}, exact McNemar p = {mcnemar["p_value"]:.2g}')
    if args.json:
        learned = totals['learned']
        payload = {
            'robot': runner.name, 'objects': args.objects, 'model': str(args.model), 'mode': args.mode,
            'settings': {name: sum(r.setting == name for r in records) for name in runner.setups},
            'grasp_check': runner.detector.grasp_check,
            'seed': args.seed, 'arm_error_max_m': runner.arm_error_m, 'pipeline': 'graph' if graph else 'in-process',
            'visual_servoing': runner.profile.visual_servoing,
            'trials': learned['trials'], 'successes': learned['successes'], 'success_rate': learned['success_rate'],
            'learned': learned, 'baseline': totals.get('control'), 'per_category': table,
            'mcnemar': mcnemar,
            'object_set': runner.world.object_set,
            'skipped_scenes': skipped, 'paper': {'success_rate': paper, 'control_success_rate': 0.31,
                                                 'per_category': paper_categories},
            'elapsed_s': round(time.perf_counter() - start, 1),
            'trial_log': [r.as_dict() for r in records],
        }
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(payload, indent=2))
        print(f'wrote {args.json}')
    return 0
