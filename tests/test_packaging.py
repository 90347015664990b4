"""A built wheel holds every task's packaged configs and data files, found by pattern (a new task's
``configs/`` ships without an entry in ``pyproject.toml``), and a run from the installed wheel uses them."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("wheel")
    # built from a copy: an in-tree build would leave build/ next to the sources
    for name in ("src", "pyproject.toml", "README.md"):
        subprocess.run(["cp", "-r", str(ROOT / name), str(folder)], check=True)
    # a task package nobody named in pyproject.toml, as a newcomer adds one
    new_task = folder / "src" / "vigor" / "tasks" / "new_task"
    (new_task / "configs").mkdir(parents=True)
    (new_task / "__init__.py").write_text('"""A new task."""\n')
    (new_task / "configs" / "vigor.yaml").write_text("iterations: 3\n")
    result = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
         str(folder / "dist"), str(folder)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    (built,) = (folder / "dist").glob("vigor-*.whl")
    return built


def test_the_wheel_holds_every_packaged_config_and_data_file(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    sources = ROOT / "src"
    expected = {
        str(path.relative_to(sources))
        for pattern in ("vigor/**/configs/*.yaml", "vigor/experiments/sweeps/*.yaml")
        for path in sources.glob(pattern)
    }
    expected |= {"vigor/tasks/panda_reacher/panda.xml", "vigor/tasks/box_pusher/demos.npz"}
    expected |= {"vigor/tasks/new_task/configs/vigor.yaml"}
    assert len(expected) > 20 and expected <= names, sorted(expected - names)


def test_a_run_from_the_installed_wheel_uses_its_packaged_config(wheel, tmp_path):
    site = tmp_path / "site"
    install = [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(wheel)]
    subprocess.run(install, check=True, capture_output=True, timeout=300)
    env = {**os.environ, "PYTHONPATH": str(site)}  # the wheel's vigor before the editable checkout's
    code = (
        "import sys, vigor, vigor.cli; assert vigor.__file__.startswith(sys.argv[1]), vigor.__file__; "
        "sys.argv = ['vigor', *sys.argv[2:]]; vigor.cli.app()"
    )
    run = tmp_path / "run"
    result = subprocess.run(
        [sys.executable, "-c", code, str(site), "train", "planar-reacher", "--iterations", "2",
         "--set", "evaluation.samples_per_component=4", "--out", str(run)],
        env=env, capture_output=True, text=True, timeout=600, cwd=tmp_path,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "ships no config" not in result.stderr
    config = yaml.safe_load((run / "config.yaml").read_text())
    packaged = yaml.safe_load((ROOT / "src/vigor/tasks/planar_reacher/configs/vigor.yaml").read_text())
    assert config["policy"] == {**config["policy"], **packaged["policy"]}  # the packaged values, not defaults
