"""The wheel holds every package: pyproject's explicit package list against the tree."""

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_every_python_package_is_in_the_wheel():
    tool = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(tool["packages"])
    mapped = {name: ROOT / path for name, path in tool["package-dir"].items()}
    found = set()
    for top in ("hopper", *mapped):
        base = mapped.get(top, ROOT / top.replace(".", "/"))
        for init in base.rglob("*.py"):
            rel = init.parent.relative_to(base)
            if "__pycache__" not in rel.parts:
                found.add(".".join((top, *rel.parts)))
    assert found <= listed, f"packages missing from pyproject.toml: {sorted(found - listed)}"
