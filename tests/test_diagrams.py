"""The rendered diagrams in diagrams/ match the diagrams the code builds now."""

from __future__ import annotations

from pathlib import Path

import pytest

from manip_system.sim.scenario import DIAGRAMS_DIR
from manip_system.viz.diagrams import canonical_dot, render_diagrams


def test_committed_diagrams_are_current(tmp_path: Path) -> None:
    written = render_diagrams(tmp_path)
    dots = [p for p in written if p.suffix == ".dot"]
    assert {p.name for p in dots} >= {"mug_on_hanger.dot", "bottle_on_tray.dot", "empty.station.dot"}
    for p in dots:
        committed = DIAGRAMS_DIR / p.name
        assert committed.is_file(), f"{committed} is missing: run `manip-system diagram`"
        assert committed.read_text() == p.read_text(), f"{committed} is stale: run `manip-system diagram`"
        assert (DIAGRAMS_DIR / p.with_suffix(".svg").name).is_file()


def test_canonical_dot_ignores_ids_and_edge_order() -> None:
    a = "digraph _7 {\ns7in -> s9:u0\ns9:y0 -> s11:u1\n}\n"
    b = "digraph _70 {\ns70:y0 -> s72:u1\ns70in -> s70:u0\n}\n"
    assert canonical_dot(a) != canonical_dot(b)  # different wiring stays different
    c = "digraph _70 {\ns72:y0 -> s74:u1\ns70in -> s72:u0\n}\n"
    assert canonical_dot(a) == canonical_dot(c)


@pytest.mark.parametrize("name", ["mug_on_hanger", "bottle_on_tray"])
def test_full_stack_diagram_names_its_subsystems(name: str) -> None:
    text = (DIAGRAMS_DIR / f"{name}.dot").read_text()
    for sub in ("station", "observer", "proposer", "supervisor", "executor"):
        assert f"name={sub}" in text, sub
