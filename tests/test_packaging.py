"""The package list in pyproject.toml names every subpackage: a plain (non-editable) install
copies only what it names, so a missing entry works in the checkout and breaks for users."""

from pathlib import Path

import tomllib

ROOT = Path(__file__).resolve().parents[1]


def test_every_subpackage_is_listed_in_pyproject():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {
        "tmskills." + p.parent.relative_to(ROOT / "tmskills").as_posix().replace("/", ".")
        for p in (ROOT / "tmskills").rglob("__init__.py")
        if p.parent != ROOT / "tmskills"
    }
    found.add("tmskills")
    installed_as = {"tmskills.envs", "tmskills.configs"}  # top-level envs/ and configs/, mapped
    missing = sorted(found - listed)
    assert not missing, f"add to [tool.setuptools] packages in pyproject.toml: {missing}"
    assert installed_as <= listed
