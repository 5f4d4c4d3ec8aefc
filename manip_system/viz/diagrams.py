"""Rendered system diagrams of every scenario: ``manip-system diagram`` writes them into diagrams/.

For each scenario YAML, the station diagram (``NAME.station.svg``) and, for task scenarios, the full
stack (``NAME.svg``: station, observer, proposer, supervisor, executor), from Drake's Graphviz output
rendered with Graphviz's ``dot``. The ``.dot`` text is written beside each picture.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

from manip_system.core.types import PoseProposals
from manip_system.sim.scenario import DIAGRAMS_DIR, list_scenarios, load_scenario
from manip_system.sim.station import build_station


class _NoProposals:
    """Stands in for the learned models when only the diagram's structure is needed."""

    def propose(self, scene, grasp, num_samples: int = 10, seed: int = 0) -> PoseProposals:
        raise RuntimeError("diagram rendering does not run the proposer")


def canonical_dot(dot: str) -> str:
    """Graphviz text with Drake's per-process system ids renumbered and edges sorted (comparable)."""
    ids: dict[str, str] = {}

    def rename(m: re.Match) -> str:
        return m.group(1) + ids.setdefault(m.group(2), str(len(ids)))

    text = re.sub(r"(\b(?:s|_|cluster|clusters))(\d+)", rename, dot)
    lines = text.splitlines()
    edges = sorted(line for line in lines if "->" in line)
    return "\n".join([line for line in lines if "->" not in line] + edges) + "\n"


def _write(dot: str, out_dir: Path, name: str) -> list[Path]:
    dot_path, svg_path = out_dir / f"{name}.dot", out_dir / f"{name}.svg"
    dot_path.write_text(canonical_dot(dot))
    out = [dot_path]
    exe = shutil.which("dot")
    if exe is not None:
        subprocess.run([exe, "-Tsvg", "-o", str(svg_path)], input=dot.encode(), check=True)
        out.append(svg_path)
    return out


def render_diagrams(out_dir: str | Path = DIAGRAMS_DIR) -> list[Path]:
    """Write every scenario's diagrams into ``out_dir``; returns the files written.

    The ``.svg`` pictures need Graphviz's ``dot`` on the PATH (``apt-get install graphviz``); without
    it only the ``.dot`` files are written.
    """
    from manip_system.systems.full_stack import build_full_stack

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for path in list_scenarios():
        scenario = load_scenario(path)
        station = build_station(scenario)
        written += _write(station.diagram.GetGraphvizString(max_depth=1), out_dir, f"{path.stem}.station")
        if scenario.task != "none":
            stack = build_full_stack(scenario, pick_proposer=_NoProposals(), place_proposer=_NoProposals())
            written += _write(stack.diagram.GetGraphvizString(max_depth=1), out_dir, path.stem)
    return written
