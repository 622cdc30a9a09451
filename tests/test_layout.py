"""The package layout's dependency direction, checked on the source: imports point one way."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("calib", "drivers", "sequencer", "sim_devices", "daq")
ALLOWED = {
    "calib": set(),
    "drivers": set(),
    "sequencer": {"calib"},
    "sim_devices": {"calib", "drivers"},
    "daq": {"sequencer", "drivers", "calib", "sim_devices"},
}
SIM_GATEWAY = ROOT / "daq" / "simulated.py"


def imports_of(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module.split(".")[0])
    return found & set(PACKAGES)


def test_imports_point_one_way() -> None:
    seen = 0
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py") if (ROOT / pkg).is_dir() else ():
            seen += 1
            wrong = imports_of(path) - ALLOWED[pkg] - {pkg}
            assert not wrong, f"{path.relative_to(ROOT)} imports {sorted(wrong)}"
            if pkg == "daq" and path != SIM_GATEWAY:
                assert "sim_devices" not in imports_of(path), (
                    f"{path.relative_to(ROOT)} imports sim_devices"
                )
    assert seen > 10


def test_licence_is_declared() -> None:
    assert (ROOT / "LICENSE").read_text().lstrip().startswith("Apache License")
    assert 'license = "Apache-2.0"' in (ROOT / "pyproject.toml").read_text()
