"""The package list for setuptools, computed from the tree (all other metadata: pyproject.toml).

Every directory holding an ``__init__.py`` under a root of ``[tool.setuptools] package-dir`` is
a package: ``labrig/`` as ``labrig``, and ``instruments/``, ``protocols/`` and ``data/`` as
``labrig.instruments``, ``labrig.protocols`` and ``labrig.data``. A new subpackage needs only
its ``__init__.py`` (tests/test_packaging.py checks the installed tree against the source).
"""

from __future__ import annotations

import tomllib
from pathlib import Path

from setuptools import find_packages, setup

HERE = Path(__file__).resolve().parent


def package_roots() -> dict[str, str]:
    """Import name -> source directory (relative to the repository), from pyproject.toml."""
    config = tomllib.loads((HERE / "pyproject.toml").read_text(encoding="utf-8"))
    roots: dict[str, str] = config["tool"]["setuptools"]["package-dir"]
    return roots


def packages() -> list[str]:
    """Every package of the distribution: each root and each subpackage found below it."""
    found: list[str] = []
    for name, directory in package_roots().items():
        found.append(name)
        found += [f"{name}.{sub}" for sub in find_packages(str(HERE / directory))
                  if f"{name}.{sub}" not in package_roots()]
    return found


if __name__ == "__main__":
    setup(packages=packages())
