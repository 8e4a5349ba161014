"""A non-editable install must carry every package: setuptools' explicit list does not pick
up subpackages by itself."""
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_every_package_folder_is_in_the_distribution():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = set()
    for top in {p.split(".")[0] for p in listed}:
        for init in (ROOT / top).rglob("__init__.py"):
            found.add(".".join(init.parent.relative_to(ROOT).parts))
    assert found == listed, f"missing from pyproject: {sorted(found - listed)}; " \
                            f"listed but absent: {sorted(listed - found)}"
