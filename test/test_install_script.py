"""scripts/install.sh refuses up front, with a message that says what to do, when the disk cannot hold the venv.

A full disk once failed CI half-way through pip ("No space left on device"); the check makes that failure say what
to fix before anything is written. The script runs from a copy in a temp folder, so no venv is touched.
"""
from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent


def _copy_script(tmp_path: Path) -> Path:
    (tmp_path / 'scripts').mkdir()
    script = tmp_path / 'scripts' / 'install.sh'
    shutil.copy(REPO_ROOT / 'scripts' / 'install.sh', script)
    return script


def test_install_stops_before_creating_the_venv_when_the_disk_is_too_full(tmp_path):
    script = _copy_script(tmp_path)
    env = dict(os.environ, DEEPGRASP_INSTALL_NEED_MB=str(10 ** 9))   # a petabyte: more than any disk here has
    done = subprocess.run(['bash', str(script)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 1
    assert 'MB free on the disk of' in done.stderr and 'free some space' in done.stderr
    assert not (tmp_path / '.venv').exists()


def test_install_goes_on_to_create_the_venv_when_there_is_room(tmp_path):
    script = _copy_script(tmp_path)
    # a python that only records that the venv step was reached (no real venv or pip in a unit test)
    fake = tmp_path / 'fake_python'
    fake.write_text('#!/usr/bin/env bash\necho "$@" >> "$(dirname "$0")/calls"\nexit 3\n')
    fake.chmod(0o755)
    env = dict(os.environ, DEEPGRASP_INSTALL_NEED_MB='1', PYTHON=str(fake))
    done = subprocess.run(['bash', str(script)], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 3                       # stopped by the fake python, not by the space check
    assert 'free some space' not in done.stderr
    assert (tmp_path / 'calls').read_text().split() == ['-m', 'venv', '.venv']
