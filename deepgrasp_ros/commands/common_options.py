"""Options shared by the commands that read a whole dataset (`deepgrasp train`, `deepgrasp evaluate`).

One definition, so that the same flag means the same thing, with the same help text, in both commands. This module
is not a subcommand itself (cli.SUBCOMMAND_MODULES does not list it).
"""
from __future__ import annotations

import argparse


def add_dataset_run_options(parser: argparse.ArgumentParser, json_help: str) -> None:
    """Add --max-images, --cache, --threads, --no-progress and --json (its help: `json_help`), in that order."""
    parser.add_argument('--max-images', type=int, metavar='N',
                        help='use only the first N images of the dataset (a reproducible prefix)')
    parser.add_argument('--cache', metavar='NPZ', help='feature cache file (read if present, else written)')
    parser.add_argument('--threads', type=int, metavar='N',
                        help='torch CPU threads (default: torch\'s choice; 1 is faster on a loaded shared machine)')
    parser.add_argument('--no-progress', action='store_true', help='no progress bars')
    parser.add_argument('--json', metavar='PATH', help=json_help)


def apply_threads(threads: int | None) -> None:
    """Set torch's CPU thread count from --threads (None leaves torch's choice); imports torch only when asked."""
    if threads is None:
        return
    from deepgrasp_ros.errors import InputError
    if threads < 1:
        raise InputError(f'--threads must be at least 1, got {threads}')
    import torch
    torch.set_num_threads(threads)
