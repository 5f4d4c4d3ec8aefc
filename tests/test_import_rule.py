"""The import rule of DESIGN.md §1: learning/ never imports pydrake; sim/ and planning/ never torch."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "manip_system"

FORBIDDEN = {
    "learning": {"pydrake"},
    "sim": {"torch", "e3nn"},
    "planning": {"torch", "e3nn"},
    "core": {"torch", "e3nn", "pydrake"},
}


def _imported_roots(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    roots = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            roots.add(node.module.split(".")[0])
            if node.module.startswith("manip_system."):
                roots.add("manip_system." + node.module.split(".")[1])
    return roots


@pytest.mark.parametrize("layer", sorted(FORBIDDEN))
def test_layer_imports(layer: str) -> None:
    files = sorted((PKG / layer).rglob("*.py"))
    if layer in ("core",):
        assert files, f"manip_system/{layer} has no modules"
    bad = []
    for f in files:
        roots = _imported_roots(f)
        for name in FORBIDDEN[layer] & roots:
            bad.append(f"{f.relative_to(PKG.parent)} imports {name}")
        # Importing a sibling layer that may pull the forbidden package counts too.
        if layer in ("sim", "planning") and {"manip_system.learning", "manip_system.systems"} & roots:
            bad.append(f"{f.relative_to(PKG.parent)} imports a torch layer")
        if layer == "learning" and {"manip_system.sim", "manip_system.planning", "manip_system.systems"} & roots:
            bad.append(f"{f.relative_to(PKG.parent)} imports a pydrake layer")
    assert not bad, "\n".join(bad)


def test_rule_checker_catches_violation(tmp_path: Path) -> None:
    f = tmp_path / "bad.py"
    f.write_text("import os\nfrom pydrake.all import MultibodyPlant\nimport torch.nn as nn\n")
    assert {"pydrake", "torch", "os"} <= _imported_roots(f)
