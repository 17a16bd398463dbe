"""Run folders: every run gets its own, even when several start within the same second."""

from services.scenario.runner import new_run_dir


def test_run_dirs_never_collide(tmp_path):
    dirs = [new_run_dir("walk", tmp_path) for _ in range(4)]
    assert len(set(dirs)) == 4 and all(d.is_dir() for d in dirs)
