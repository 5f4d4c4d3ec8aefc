"""Distractors start clear of the support (the tray or hanger base and its pedestal): a distractor
drawn where its footprint would meet the support's is drawn again."""

from __future__ import annotations

import numpy as np
import pytest

from manip_system.sim import tasks
from manip_system.sim.tasks import (
    CLUTTER_SUPPORT_GAP,
    TASK_OBJECTS,
    clutter_radius,
    footprint_distance,
    sample_task_scenario,
    support_footprint,
)

#: The evaluation scene whose sphere sat wedged in the tray and its pedestal before the redraw.
WEDGED = ("bottle_on_tray", "all_combined", 616)


def test_footprint_distance_is_zero_inside_and_euclidean_outside():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    assert footprint_distance(square, (0.3, 0.6)) == 0.0
    assert footprint_distance(square[::-1], (0.3, 0.6)) == 0.0  # either winding
    assert footprint_distance(square, (2.0, 0.5)) == pytest.approx(1.0)
    assert footprint_distance(square, (-0.5, 0.2)) == pytest.approx(0.5)
    assert footprint_distance(square, (2.0, 2.0)) == pytest.approx(np.sqrt(2.0))


def test_the_support_footprint_is_its_underside_seen_from_above():
    scenario = sample_task_scenario("bottle_on_tray", 0)
    tray = next(o for o in scenario.objects if o.name == "tray")
    hx, hy = tasks.support_half_extents(tray, scenario)
    poly = support_footprint(tray, scenario)
    centre = np.asarray(tray.pose.xyz[:2])
    assert np.allclose(poly.mean(axis=0), centre, atol=1e-9)
    edges = np.linalg.norm(np.roll(poly, -1, axis=0) - poly, axis=1)
    assert sorted(np.round(edges, 9)) == sorted(np.round([2 * hx, 2 * hy, 2 * hx, 2 * hy], 9))


@pytest.mark.parametrize("task", ["bottle_on_tray", "mug_on_hanger"])
@pytest.mark.parametrize("split, seed0", [("all_combined", 600), ("unseen_clutter", 900), ("default", 500)])
def test_every_distractor_starts_clear_of_the_support(task, split, seed0):
    checked = 0
    for seed in range(seed0, seed0 + 25):
        scenario = sample_task_scenario(task, seed, split)
        support = next(o for o in scenario.objects if o.name == TASK_OBJECTS[task][1])
        poly = support_footprint(support, scenario)
        for spec in (o for o in scenario.objects if o.name.startswith("clutter")):
            gap = footprint_distance(poly, spec.pose.xyz[:2]) - clutter_radius(spec, scenario)
            assert gap >= CLUTTER_SUPPORT_GAP - 1e-12, (seed, spec.name, gap)
            checked += 1
    assert checked >= 10  # the splits draw 0-2 distractors a scene


def test_the_wedged_sphere_is_drawn_again_clear_of_the_tray():
    task, split, seed = WEDGED
    scenario = sample_task_scenario(task, seed, split)
    tray = next(o for o in scenario.objects if o.name == "tray")
    sphere = next(o for o in scenario.objects if o.name == "clutter0")
    assert sphere.family == "sphere"
    gap = footprint_distance(support_footprint(tray, scenario), sphere.pose.xyz[:2]) - clutter_radius(sphere, scenario)
    assert gap >= CLUTTER_SUPPORT_GAP
    # It had been drawn 1 cm from the tray's centre line: inside the tray seen from above.
    assert np.linalg.norm(np.subtract(sphere.pose.xyz[:2], (0.7087, 0.1372))) > 0.05
