"""The installed package is the source tree: a plain (non-editable) install, built the way
``make typecheck`` builds it, holds every tracked file of ``labrig/``, ``instruments/``,
``protocols/`` and ``data/`` at the import path ``pyproject.toml``'s package-dir maps it to, and
the build warns about nothing (e.g. a data directory left out of the package list)."""

from __future__ import annotations

import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _roots() -> dict[str, str]:
    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    return config["tool"]["setuptools"]["package-dir"]


def _tracked(directory: str) -> list[str]:
    out = subprocess.run(["git", "ls-files", "--", directory], cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout
    return [line for line in out.splitlines() if line]


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    # built from the tracked files alone, as from a fresh clone (an in-tree build/lib would
    # carry modules deleted since into the wheel)
    source = tmp_path_factory.mktemp("source")
    for rel in _tracked("."):
        if (ROOT / rel).is_file():
            (source / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, source / rel)
    target = tmp_path_factory.mktemp("install")
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "-v", "--no-deps",
                           "--no-build-isolation", "--no-compile", "--target", str(target),
                           str(source)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return target, proc.stdout + proc.stderr


def test_every_tracked_file_is_installed_at_its_import_path(installed):
    target, _ = installed
    expected: set[Path] = set()
    for package, directory in _roots().items():
        files = _tracked(directory)
        assert files, f"package-dir {package} -> {directory}/ holds no tracked file"
        for rel in files:
            inside = Path(rel).relative_to(directory)
            expected.add(Path(*package.split("."), inside))
    installed_files = {p.relative_to(target) for p in (target / "labrig").rglob("*")
                       if p.is_file() and "__pycache__" not in p.parts}
    assert sorted(map(str, expected - installed_files)) == []
    assert sorted(map(str, installed_files - expected)) == []


def test_every_source_directory_with_code_is_an_installed_package(installed):
    target, _ = installed
    source_packages = set()
    for package, directory in _roots().items():
        for rel in _tracked(directory):
            parent = Path(rel).relative_to(directory).parent
            source_packages.add(".".join([package, *parent.parts]))
    installed_packages = {".".join(p.parent.relative_to(target).parts)
                          for p in (target / "labrig").rglob("__init__.py")}
    assert source_packages == installed_packages


def test_the_build_warns_about_nothing(installed):
    _, log = installed
    # "byte-compiling is disabled" answers --no-compile; anything else is setuptools' complaint
    lines = [line for line in log.splitlines()
             if ("warn" in line.lower() or "absent from" in line or "deprecat" in line.lower())
             and "byte-compiling is disabled" not in line]
    assert lines == []


def test_a_module_of_each_root_imports_from_the_installed_copy(installed):
    target, _ = installed
    code = ("import sys; sys.path.insert(0, sys.argv[1]); import importlib\n"
            "for name in ('labrig.transport', 'labrig.instruments.keysight_33500b.driver',\n"
            "             'labrig.protocols.preload', 'labrig.data.motors'):\n"
            "    mod = importlib.import_module(name)\n"
            "    assert mod.__file__.startswith(sys.argv[1]), (name, mod.__file__)\n"
            "from labrig.physics.params import preset_names; print(' '.join(preset_names()))")
    proc = subprocess.run([sys.executable, "-c", code, str(target)], capture_output=True,
                          text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    presets = {p.stem for p in (ROOT / "data" / "motors").glob("*.toml")}
    assert set(proc.stdout.split()) == presets
