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


def _package_of(path: Path, root: Path) -> tuple[str, ...]:
    """The package a module's relative imports start from: its directory, as dotted parts."""
    return path.relative_to(root).parent.parts


def resolve(node: ast.ImportFrom, package: tuple[str, ...]) -> tuple[str, ...] | None:
    """The absolute module of a `from ... import` as parts, None if it climbs above the
    top-level package (`from .. import x` in a top-level package's module)."""
    if node.level == 0:
        return tuple((node.module or "").split("."))
    up = node.level - 1
    if up >= len(package):
        return None
    base = package[: len(package) - up]
    return base + (tuple(node.module.split(".")) if node.module else ())


def imports_of(path: Path, root: Path = ROOT) -> tuple[set[str], list[str]]:
    """Top-level project packages a module imports, absolute and relative imports alike, and
    the relative imports that climb out of the project's packages."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = _package_of(path, root)
    found: set[str] = set()
    escapes: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            target = resolve(node, package)
            if target is None:
                escapes.append(f"line {node.lineno}: {'.' * node.level}{node.module or ''}")
            else:
                found.add(target[0])
    return found & set(PACKAGES), escapes


def check_tree(root: Path) -> tuple[int, list[str]]:
    """Modules seen under `root` and every import that breaks the layout's direction."""
    seen, problems = 0, []
    for pkg in PACKAGES:
        for path in (root / pkg).rglob("*.py") if (root / pkg).is_dir() else ():
            seen += 1
            found, escapes = imports_of(path, root)
            where = path.relative_to(root)
            problems += [f"{where}: relative import beyond the package: {e}" for e in escapes]
            wrong = found - ALLOWED[pkg] - {pkg}
            if wrong:
                problems.append(f"{where} imports {sorted(wrong)}")
            gateway = root / SIM_GATEWAY.relative_to(ROOT)
            if pkg == "daq" and path != gateway and "sim_devices" in found:
                problems.append(f"{where} imports sim_devices")
    return seen, problems


def test_imports_point_one_way() -> None:
    seen, problems = check_tree(ROOT)
    assert not problems, problems
    assert seen > 10


def test_relative_imports_are_resolved_and_checked(tmp_path: Path) -> None:
    files = {
        "calib/__init__.py": "from . import kin\nfrom .kin import fk\n",
        "calib/kin.py": "from .sub.deep import x\n",
        "calib/sub/deep.py": "from .. import kin\nfrom ..kin import fk\n",
        "drivers/can.py": "from .. import calib\n",  # above the top-level package
        "daq/sub/x.py": "from ...sim_devices import synth\nfrom ..simulated import y\n",
        "daq/simulated.py": "from sim_devices import synth\n",
        "sim_devices/synth.py": "def f():\n    from ..daq import cli\n",
    }
    for rel, text in files.items():
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text(text)
    assert imports_of(tmp_path / "calib/sub/deep.py", tmp_path) == ({"calib"}, [])
    assert imports_of(tmp_path / "daq/sub/x.py", tmp_path) == ({"daq"}, ["line 1: ...sim_devices"])
    seen, problems = check_tree(tmp_path)
    assert seen == len(files)
    assert sorted(problems) == [
        "daq/sub/x.py: relative import beyond the package: line 1: ...sim_devices",
        "drivers/can.py: relative import beyond the package: line 1: ..",
        "sim_devices/synth.py: relative import beyond the package: line 2: ..daq",
    ]
    # within its package a relative import is the package itself: allowed, and resolved
    (tmp_path / "calib/kin.py").write_text("from . import sub\nfrom drivers import can\n")
    assert imports_of(tmp_path / "calib/kin.py", tmp_path) == ({"calib", "drivers"}, [])
    assert "calib/kin.py imports ['drivers']" in check_tree(tmp_path)[1]


def test_licence_is_declared() -> None:
    assert (ROOT / "LICENSE").read_text().lstrip().startswith("Apache License")
    assert 'license = "Apache-2.0"' in (ROOT / "pyproject.toml").read_text()
