"""The package installs like one: a built wheel carries the bundled configuration, and the product runs
from it in a directory that is not the source tree."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _declared_packages() -> list[str]:
    return list(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])


def test_every_package_on_disk_is_declared() -> None:
    """pyproject.toml lists the packages by hand (the bundled configuration needs a package-dir mapping):
    a package added on disk but not listed would be missing from the wheel."""
    on_disk = {
        ".".join(init.parent.relative_to(ROOT).parts)
        for top in ("fdi_monitor", "sim_bridge")
        for init in (ROOT / top).rglob("__init__.py")
        if "__pycache__" not in init.parts
    }
    declared = set(_declared_packages())
    assert on_disk - declared == set(), "packages on disk but not in pyproject.toml [tool.setuptools] packages"
    assert declared - on_disk == {"fdi_monitor.bundled"}


@pytest.fixture(scope="module")
def wheel_install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The project built as a wheel (not editable) and unpacked into its own directory, without its
    dependencies (the test interpreter has them)."""
    # built from a copy of the tracked files: an in-tree build/ directory would keep files deleted since
    # the previous build and put them in the wheel
    source = tmp_path_factory.mktemp("source")
    tracked = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, check=True, capture_output=True).stdout
    for name in tracked.decode().split("\0"):
        if name and (ROOT / name).is_file():
            (source / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, source / name)
    build = tmp_path_factory.mktemp("wheel")
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(build), str(source)],
        check=True, capture_output=True, timeout=300,
    )
    (wheel,) = build.glob("eagle_eye_fdi-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    for bundled in ("eagle_eye.toml", "monitor.toml", "sitl.toml", "scenarios/paper-combined.toml"):
        assert f"fdi_monitor/bundled/{bundled}" in names
    target = tmp_path_factory.mktemp("site")
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--no-compile", "-q", "--target", str(target),
         str(wheel)],
        check=True, capture_output=True, timeout=300,
    )
    return target


def _run_installed(site: Path, cwd: Path, *args: str, timeout: float) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(site)}
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


@pytest.mark.slow
def test_installed_wheel_finds_its_bundled_files(wheel_install: Path, tmp_path: Path) -> None:
    done = _run_installed(
        wheel_install, tmp_path, "-c",
        "import fdi_monitor, fdi_monitor.config as c; print(fdi_monitor.__file__); print(c.CONFIG_DIR); "
        "print(c.resolve_config_path('config/scenarios/paper-combined.toml'))",
        timeout=60,
    )
    assert done.returncode == 0, done.stderr
    module, config_dir, scenario = done.stdout.split()
    assert Path(module).is_relative_to(wheel_install), "the wheel's copy must be the one imported"
    assert Path(config_dir) == wheel_install / "fdi_monitor" / "bundled"
    assert Path(scenario) == wheel_install / "fdi_monitor" / "bundled" / "scenarios" / "paper-combined.toml"


@pytest.mark.slow
@pytest.mark.network
def test_demo_runs_from_the_installed_wheel_in_another_directory(wheel_install: Path, tmp_path: Path) -> None:
    """``fdi-monitor demo`` from the wheel, run where there is no ``config/``: the SITL subprocess, the
    monitor and the report all use the bundled files; the paper's combined scenario is identified."""
    out = tmp_path / "report"
    done = _run_installed(wheel_install, tmp_path, "-m", "fdi_monitor.cli", "demo", "--speedup", "8", "--no-plots",
                          "--out", str(out), timeout=110)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    result = json.loads((out / "result.json").read_text())
    declared = {(e["target"], e["mode"]) for e in result["events"] if e["action"] == "declared"}
    assert ("sensor:gps", "no_signal") in declared
    sitl = _run_installed(wheel_install, tmp_path, "-m", "sim_bridge.cli", "--offline",
                          "--scenario", "config/scenarios/paper-double-sensor.toml",
                          "--plot", str(tmp_path / "sitl.png"), timeout=110)
    assert sitl.returncode == 0, sitl.stderr
    assert (tmp_path / "sitl.png").is_file()
