"""Oracle versus physics: execute the oracle's positive and negative rectangles with the free-floating gripper.

    python -m deepgrasp_ros.sim.physics_check --positives 200 --negatives 200 --json OUT.json

For each gripper setting (baxter_wide, baxter_thin, pr2) the labels come from the oracle parametrised with that
setting (its opening and closed width), and every label is executed physically: approach along the grasp frame's
approach axis from 10 cm, close with the grip force, lift 30 cm, hold 1 s, success if the object is still between
the fingers and lifted. Training objects only (the reserved test objects are not used for tuning).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter

import numpy as np

from deepgrasp_ros.sim.gripper import GRIPPER_SETTINGS, gripper_spec


def check_setting(setting: str, positives: int, negatives: int, seed: int = 0, objects: str = 'train',
                  progress: bool = True, max_scenes: int = 2000) -> dict:
    """Execute at least `positives` positive and `negatives` negative oracle labels; success rates and reasons."""
    from deepgrasp_ros.sim.world import SimWorld
    spec = gripper_spec(setting)
    world = SimWorld(seed=seed, objects=objects)
    results = {True: [], False: []}
    kinds: dict[str, list[bool]] = {}
    failure_reasons: Counter = Counter()
    scenes = 0
    start = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=positives + negatives, desc=f'physics {setting}', unit='grasp')
    try:
        while (len(results[True]) < positives or len(results[False]) < negatives) and scenes < max_scenes:
            scenes += 1
            world.new_scene()
            frame = world.render(noise=False)
            for label in world.labels_for_frame(frame, spec=spec):
                wanted = positives if label.positive else negatives
                if len(results[label.positive]) >= wanted:
                    continue
                outcome = world.execute_rectangle(frame, label.corners, spec)
                results[label.positive].append(outcome.success)
                kinds.setdefault(label.kind, []).append(outcome.success)
                if label.positive and not outcome.success:
                    failure_reasons[outcome.reason] += 1
                if bar is not None:
                    bar.update(1)
    finally:
        if bar is not None:
            bar.close()
        world.close()
    return {
        'setting': setting, 'open_width_m': spec.open_width_m, 'closed_width_m': spec.closed_width_m,
        'positives': len(results[True]), 'negatives': len(results[False]),
        'positive_success_rate': float(np.mean(results[True])) if results[True] else None,
        'negative_success_rate': float(np.mean(results[False])) if results[False] else None,
        'success_rate_by_kind': {k: {'n': len(v), 'success_rate': float(np.mean(v))} for k, v in sorted(kinds.items())},
        'positive_failure_reasons': dict(failure_reasons), 'scenes': scenes,
        'seconds': float(time.perf_counter() - start),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog='python -m deepgrasp_ros.sim.physics_check', description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--settings', nargs='+', default=list(GRIPPER_SETTINGS), choices=list(GRIPPER_SETTINGS))
    parser.add_argument('--positives', type=int, default=200)
    parser.add_argument('--negatives', type=int, default=200)
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--json', metavar='PATH', help='write the results as JSON')
    parser.add_argument('--no-progress', action='store_true')
    args = parser.parse_args(argv)
    if args.positives < 1 or args.negatives < 1:
        print('physics_check: --positives and --negatives must be at least 1', file=sys.stderr)
        return 2
    report = {}
    for setting in args.settings:
        result = check_setting(setting, args.positives, args.negatives, seed=args.seed, progress=not args.no_progress)
        report[setting] = result
        print(f'{setting:12s} positives {result["positive_success_rate"]:.3f} (n={result["positives"]})  '
              f'negatives {result["negative_success_rate"]:.3f} (n={result["negatives"]})  '
              f'{result["scenes"]} scenes, {result["seconds"]:.0f} s')
        for kind, row in result['success_rate_by_kind'].items():
            print(f'    {kind:18s} n={row["n"]:4d} physical success {row["success_rate"]:.3f}')
        if result['positive_failure_reasons']:
            print(f'    positive failures: {result["positive_failure_reasons"]}')
    if args.json:
        with open(args.json, 'w') as handle:
            json.dump(report, handle, indent=1)
    return 0


if __name__ == '__main__':
    sys.exit(main())
