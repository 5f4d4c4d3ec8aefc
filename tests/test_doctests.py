"""The runnable examples in the public modules' docstrings run and print what they show."""

from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = [
    "manip_system.learning.dataset",
    "manip_system.learning.introspect",
    "manip_system.learning.neighbors",
    "manip_system.learning.pointcloud",
    "manip_system.learning.schedules",
    "manip_system.learning.score_model",
    "manip_system.learning.se3",
    "manip_system.sim.scenario",
    "manip_system.viz.notebook_tools",
]


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_run(name: str) -> None:
    import torch

    torch.set_num_threads(1)
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0, f"{name} has no examples"
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples in {name} failed"
