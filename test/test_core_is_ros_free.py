"""deepgrasp_ros.core and deepgrasp_ros.sim never import rclpy, not even indirectly (DESIGN.md section 2)."""
from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

from deepgrasp_ros.ros_env import loopback_environment

PACKAGE_DIR = Path(__file__).resolve().parent.parent / 'deepgrasp_ros'
ROS_FREE = ('core', 'sim')

# Walks the packages, imports every module (skipping none), then reports what got imported.
IMPORT_ALL = r'''
import importlib, json, pkgutil, sys
names, failures = [], {}
for package_name in ('deepgrasp_ros.core', 'deepgrasp_ros.sim'):
    package = importlib.import_module(package_name)
    names.append(package_name)
    for info in pkgutil.walk_packages(package.__path__, prefix=package_name + '.'):
        names.append(info.name)
        try:
            importlib.import_module(info.name)
        except Exception as error:
            failures[info.name] = f'{type(error).__name__}: {error}'
ros = sorted(m for m in sys.modules if m == 'rclpy' or m.startswith('rclpy.') or m.startswith('rosidl'))
print('RESULT ' + json.dumps({'modules': names, 'failures': failures, 'ros_modules': ros,
                              'nodes_imported': 'deepgrasp_ros.nodes' in sys.modules}))
'''


def run_import_all() -> dict:
    result = subprocess.run([sys.executable, '-c', IMPORT_ALL], capture_output=True, text=True, timeout=240,
                            env=loopback_environment(), cwd=str(PACKAGE_DIR.parent))
    lines = [line for line in result.stdout.splitlines() if line.startswith('RESULT ')]
    assert result.returncode == 0 and lines, f'import walk failed:\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}'
    return json.loads(lines[-1][len('RESULT '):])


def test_importing_every_core_and_sim_module_does_not_load_rclpy():
    # listed before the walk, so that a file added meanwhile cannot make the comparison below fail spuriously
    on_disk = {'deepgrasp_ros.' + '.'.join(p.relative_to(PACKAGE_DIR).with_suffix('').parts)
               for area in ROS_FREE for p in (PACKAGE_DIR / area).rglob('*.py') if p.name != '__init__.py'}
    report = run_import_all()
    assert not report['failures'], f'modules that do not import: {report["failures"]}'
    assert report['ros_modules'] == [], f'rclpy pulled in by core/sim: {report["ros_modules"][:10]}'
    assert not report['nodes_imported']
    # the walk really covered the package (guards against an empty walk passing silently)
    assert on_disk <= set(report['modules'])
    assert {'deepgrasp_ros.core.rectangles', 'deepgrasp_ros.core.rgbd', 'deepgrasp_ros.core.cornell',
            'deepgrasp_ros.core.splits'} <= set(report['modules'])


def test_no_source_file_in_core_or_sim_mentions_an_rclpy_import():
    # catches imports inside functions, which the import walk above does not execute
    offenders = []
    for area in ROS_FREE:
        for path in sorted((PACKAGE_DIR / area).rglob('*.py')):
            tree = ast.parse(path.read_text(encoding='utf-8'), filename=str(path))
            for node in ast.walk(tree):
                if isinstance(node, ast.Import):
                    names = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    top = name.split('.')[0]
                    if top in ('rclpy', 'rosidl_runtime_py', 'sensor_msgs', 'geometry_msgs', 'std_msgs',
                               'std_srvs', 'trajectory_msgs', 'visualization_msgs') \
                            or name.startswith('deepgrasp_ros.nodes'):
                        offenders.append(f'{path.relative_to(PACKAGE_DIR)}:{node.lineno} imports {name}')
    assert not offenders, '\n'.join(offenders)
