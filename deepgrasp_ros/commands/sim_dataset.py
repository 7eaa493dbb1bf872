"""`deepgrasp sim-dataset`: a simulated grasping dataset in the Cornell layout (pybullet, CPU rendering)."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from deepgrasp_ros.errors import InputError


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        'sim-dataset', help='generate a simulated RGB-D grasping dataset in the Cornell layout',
        description='Drop pybullet_data objects on a white table, render them with a Kinect-like camera '
                    '(640x480, structured-light depth noise), label positive and negative grasp rectangles with an '
                    'analytic parallel-jaw oracle, and write the Cornell folder layout (NN/pcdNNNNr.png, d.tiff, '
                    'cpos.txt, cneg.txt, mask.png, meta.json, backgrounds/, backgroundMapping.txt, objects.txt, '
                    'dataset.json). Deterministic for a seed. Objects: train = random_urdfs 000-899 + toy/household '
                    'meshes, test = the reserved random_urdfs 900-999, all = both.',
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument('--out', required=True, help='output folder (must not exist, or be empty)')
    parser.add_argument('--images', type=int, required=True, help='number of images')
    parser.add_argument('--seed', type=int, default=0, help='random seed (same seed, same dataset)')
    parser.add_argument('--objects', default='train', help='object set: train, test or all')
    parser.add_argument('--objects-per-scene', type=int, default=1, help='objects dropped in each scene')
    parser.add_argument('--views-per-object', type=int, default=4,
                        help='images per object (new drop and camera pose each), like Cornell\'s several views')
    parser.add_argument('--workers', type=int, default=1, help='worker processes (results do not depend on it)')
    parser.add_argument('--preview', metavar='PNG', help='also write a contact sheet of the first images with '
                        'positives (green) and negatives (red); plates are the thicker edges')
    parser.add_argument('--preview-images', type=int, default=12, help='images in the contact sheet')
    parser.add_argument('--json', metavar='PATH', help='write the summary as JSON')
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')
    parser.set_defaults(func=run)


def run(args) -> int:
    from deepgrasp_ros.sim.dataset_writer import DatasetRecipe, write_dataset
    recipe = DatasetRecipe(images=args.images, seed=args.seed, objects=args.objects,
                           objects_per_scene=args.objects_per_scene, views_per_object=args.views_per_object)
    recipe.validate()
    if args.preview and not str(args.preview).lower().endswith('.png'):
        raise InputError(f'--preview must name a .png file, got {args.preview}')
    summary = write_dataset(args.out, recipe, workers=args.workers, progress=not args.no_progress)
    print(f'wrote {summary["images"]} images of {summary["objects"]} objects ({args.objects}) to {args.out}')
    print(f'  positives per image {summary["positives_per_image"]:.2f} (min {summary["positives_min"]}), '
          f'negatives per image {summary["negatives_per_image"]:.2f} (min {summary["negatives_min"]})')
    print(f'  negative kinds: ' + ', '.join(f'{k} {v}' for k, v in sorted(summary['negative_kinds'].items())))
    print(f'  missing depth {100 * summary["missing_depth_fraction"]:.1f}% of pixels, '
          f'{summary["scene_attempts_per_image"]:.2f} drops per image')
    print(f'  {summary["seconds"]:.1f} s, {summary["images_per_second"]:.2f} images/s with {summary["workers"]} '
          f'worker(s)')
    if args.preview:
        from deepgrasp_ros.sim.preview import write_preview
        write_preview(args.out, args.preview, count=args.preview_images)
        print(f'  preview: {args.preview}')
        summary['preview'] = str(args.preview)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        with open(args.json, 'w') as handle:
            json.dump(summary, handle, indent=1)
    return 0
