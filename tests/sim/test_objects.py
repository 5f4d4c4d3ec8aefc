"""Procedural object families and model-file objects: sampling, SDF, mass, semantic frames, holes."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from _worlds import table_world
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph, MultibodyPlant
from pydrake.systems.framework import DiagramBuilder

from manip_system.sim.objects import (
    FAMILIES,
    SPLITS,
    Bottle,
    ClutterItem,
    ContactSpec,
    Hanger,
    ModelFileObject,
    Mug,
    ParamRange,
    Tray,
    sample_object,
)
from manip_system.sim.objects.clutter import DENSITY_RANGE, DIM_RANGES

WSG_FULL_OPEN = 0.107


class Scene:
    """One plant with objects placed apart, and signed-distance queries in their frames."""

    def __init__(self, objects: dict[str, object], poses: dict[str, np.ndarray] | None = None):
        builder = DiagramBuilder()
        self.plant, self.scene_graph = AddMultibodyPlantSceneGraph(builder, 0.001)
        self.instances = {name: obj.add_to_plant(self.plant, name) for name, obj in objects.items()}
        self.plant.Finalize()
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()
        pc = self.plant.GetMyMutableContextFromRoot(self.context)
        self.X_WO = {}
        for k, (name, obj) in enumerate(objects.items()):
            X = (poses or {}).get(name)
            if X is None:
                X = np.eye(4)
                X[0, 3] = 1.0 * k
            self.X_WO[name] = X
            body = self.plant.GetBodyByName(obj.LINK, self.instances[name])
            self.plant.SetFreeBodyPose(pc, body, RigidTransform(X))
        self.query = self.scene_graph.get_query_output_port().Eval(
            self.scene_graph.GetMyContextFromRoot(self.context)
        )
        self.inspector = self.scene_graph.model_inspector()

    def distance(self, name: str, p_O, threshold: float = 0.2) -> float:
        """Signed distance from a point (in object ``name``'s frame) to that object's geometry."""
        p_W = self.X_WO[name][:3, :3] @ np.asarray(p_O, float) + self.X_WO[name][:3, 3]
        best = np.inf
        for d in self.query.ComputeSignedDistanceToPoint(p_W, threshold):
            frame = self.inspector.GetFrameId(d.id_G)
            body = self.plant.GetBodyFromFrameId(frame)
            if body is not None and body.model_instance() == self.instances[name]:
                best = min(best, d.distance)
        return best


@pytest.fixture(scope="module")
def mugs():
    return [Mug.sample(s, split) for split in SPLITS for s in range(3)]


@pytest.fixture(scope="module")
def mug_scene(mugs):
    return Scene({f"mug{k}": m for k, m in enumerate(mugs)})


@pytest.mark.parametrize("family", sorted(FAMILIES))
def test_sampling_is_deterministic_and_split_disjoint(family):
    cls = FAMILIES[family]
    assert cls.sample(7) == cls.sample(7) == sample_object(family, 7)
    assert cls.sample(np.random.default_rng(7)) == cls.sample(7)
    assert cls.sample(7) != cls.sample(8)
    assert cls.sample(7, "seen") != cls.sample(7, "unseen")
    for split, other in (("seen", "unseen"), ("unseen", "seen")):
        for s in range(40):
            obj = cls.sample(s, split)
            assert obj.in_split(split), (family, split, s)
            assert not obj.in_split(other), (family, split, s)
    ranges = (
        list(cls.RANGES.values())
        if cls is not ClutterItem
        else [
            *itertools.chain(*DIM_RANGES.values()),
            DENSITY_RANGE,
        ]
    )
    assert ranges
    for r in ranges:  # every interval of one split is disjoint from every one of the other
        for (lo, hi), (ulo, uhi) in itertools.product(r.seen, r.unseen):
            assert hi < ulo or uhi < lo


def test_sampled_values_stay_in_their_ranges():
    for s in range(25):
        m = Mug.sample(s, "unseen")
        for name, r in Mug.RANGES.items():
            v = getattr(m, name)
            assert any(lo <= v <= hi for lo, hi in r.unseen), (name, v)
        c = ClutterItem.sample(s)
        assert c.kind in ("box", "can", "sphere")
        assert all(0 <= x <= 1 for x in c.rgba)


def test_bad_parameters_and_splits_are_named():
    with pytest.raises(ValueError, match="Mug.wall"):
        Mug(wall=0.02)
    with pytest.raises(ValueError, match="Mug.radius"):
        Mug(radius=-0.01)
    with pytest.raises(ValueError, match="handle_reach"):
        Mug(handle_reach=0.012)
    with pytest.raises(ValueError, match="Bottle.cap_radius"):
        Bottle(cap_radius=0.006)
    with pytest.raises(ValueError, match="split"):
        Mug.sample(0, "train")
    with pytest.raises(ValueError, match="Tray.rgba"):
        Tray(rgba=(1.0, 0.0, 2.0, 1.0))
    assert Mug(rgba=[1, 0, 0, 1]) == Mug(rgba=(1.0, 0.0, 0.0, 1.0))  # YAML lists welcome
    with pytest.raises(ValueError, match="overlaps"):
        ParamRange(((0.0, 1.0),), ((0.5, 2.0),))
    with pytest.raises(ValueError, match="ContactSpec.model"):
        ContactSpec(model="soft")
    with pytest.raises(ValueError, match="unknown object family"):
        sample_object("teapot", 0)


@pytest.mark.parametrize("split", SPLITS)
def test_sdf_parses_with_the_expected_mass(split, tmp_path):
    objs = {name: cls.sample(11, split) for name, cls in FAMILIES.items()}
    plant = MultibodyPlant(0.0)
    insts = {name: obj.add_to_plant(plant, name) for name, obj in objs.items()}
    path = objs["mug"].write_sdf(tmp_path / "mug.sdf", "mug_file")
    assert "drake:proximity_properties" in path.read_text()
    plant.Finalize()
    ctx = plant.CreateDefaultContext()
    for name, obj in objs.items():
        body = plant.GetBodyByName(obj.LINK, insts[name])
        assert body.get_mass(ctx) == pytest.approx(obj.mass, rel=1e-6)
        M = body.CalcSpatialInertiaInBodyFrame(ctx)
        assert M.IsPhysicallyValid()
        assert np.allclose(M.get_com(), obj.spatial_inertia().get_com(), atol=1e-9)
    m, b = objs["mug"], objs["bottle"]
    lo, hi = (0.1, 0.3)
    assert lo <= m.mass <= hi and 0.2 <= b.mass <= 0.4
    for frame in ("handle", "rim_grasp"):
        assert plant.HasFrameNamed(frame, insts["mug"])
    X_OH = plant.GetFrameByName("handle", insts["mug"]).CalcPoseInBodyFrame(ctx).GetAsMatrix4()
    assert np.allclose(X_OH, m.X_OH, atol=1e-8)
    assert plant.HasFrameNamed("peg", insts["hanger"])
    assert plant.HasFrameNamed("surface", insts["tray"])


def test_mass_properties_match_closed_forms():
    m = Mug()
    r, w, h, tb = m.radius, m.wall, m.height, m.bottom
    pts = m.handle_centreline()
    arc = np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()
    v_expected = (
        np.pi * (r**2 - (r - w) ** 2) * (h - tb) + np.pi * r**2 * tb + np.pi * m.handle_bar**2 * arc
    )
    v_unit = sum(e.get_mass() for e in m.mass_elements())  # unit density: mass = volume
    assert v_unit == pytest.approx(v_expected, rel=0.03)
    # Uniform shell: the centre of mass sits low (heavy bottom) and towards the handle.
    com = m.spatial_inertia().get_com()
    assert 0 < com[0] < 0.01 and abs(com[1]) < 1e-12 and 0.3 * h < com[2] < 0.5 * h

    t = Tray()
    L, W, pt, rh, rt = t.length, t.width, t.plate_thickness, t.rim_height, t.rim_thickness
    v_tray = L * W * (pt + rh) - (L - 2 * rt) * (W - 2 * rt) * rh
    assert sum(e.get_mass() for e in t.mass_elements()) == pytest.approx(v_tray, rel=1e-9)
    I = t.spatial_inertia().Shift(t.spatial_inertia().get_com()).CalcRotationalInertia()
    assert I.CopyToFullMatrix3()[2, 2] > I.CopyToFullMatrix3()[0, 0] > 0

    b = Bottle()
    rb, hb, hs = b.body_radius, b.body_height, b.shoulder_height
    v_bottle = (
        np.pi * rb**2 * hb
        + 2 / 3 * np.pi * rb**2 * hs
        + np.pi * b.neck_radius**2 * b.neck_height
        + np.pi * b.cap_radius**2 * b.cap_height
    )
    assert sum(e.get_mass() for e in b.mass_elements()) == pytest.approx(v_bottle, rel=1e-9)
    z_com = (
        np.pi * rb**2 * hb * hb / 2
        + 2 / 3 * np.pi * rb**2 * hs * (hb + 3 * hs / 8)
        + np.pi * b.neck_radius**2 * b.neck_height * (b.z_shoulder_top + b.neck_height / 2)
        + np.pi * b.cap_radius**2 * b.cap_height * (b.z_cap_bottom + b.cap_height / 2)
    ) / v_bottle
    assert b.spatial_inertia().get_com()[2] == pytest.approx(z_com, rel=1e-9)


def test_mug_handle_hole_is_open(mugs, mug_scene):
    for k, m in enumerate(mugs):
        name = f"mug{k}"
        X_OH = m.X_OH
        centre, axis = X_OH[:3, 3], X_OH[:3, 2]
        assert np.allclose(axis, [0, 1, 0])
        # Along the hole's axis, through the hole: clear of the mug by more than a peg radius.
        along = [mug_scene.distance(name, centre + s * axis) for s in np.linspace(-0.04, 0.04, 17)]
        assert min(along) > 0.0065, (k, min(along))
        assert 0.0065 < mug_scene.distance(name, centre) <= m.hole_width / 2 + 1e-3
        # The same line moved onto the handle bar (or into the body) hits the mug.
        p_bar = np.array([m.handle_x0 + m.handle_reach, 0.0, m.handle_z])
        assert mug_scene.distance(name, p_bar) < -0.8 * m.handle_bar
        p_wall = np.array([m.radius - m.wall / 2, 0.0, m.handle_z])
        assert mug_scene.distance(name, p_wall) < 0
        # Inside the cup is empty, the bottom is solid.
        z_mid = (m.bottom + m.height) / 2
        free = min(m.radius - m.wall, (m.height - m.bottom) / 2)
        assert mug_scene.distance(name, [0, 0, z_mid]) == pytest.approx(free, abs=1e-4)
        assert mug_scene.distance(name, [0, 0, m.bottom / 2]) < 0


def test_mug_rim_grasps_straddle_the_wall(mugs, mug_scene):
    for k, m in enumerate(mugs):
        name = f"mug{k}"
        grasps = m.rim_grasp_poses(6)
        assert grasps.shape == (6, 4, 4)
        for X_OG in grasps:
            R = X_OG[:3, :3]
            assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.linalg.det(R) > 0
            assert np.allclose(X_OG[:3, 2], [0, 0, -1])  # approach from above
            p, x = X_OG[:3, 3], X_OG[:3, 0]
            assert abs(np.arctan2(p[1], p[0])) >= m.handle_clearance_angle() - 1e-9
            assert m.height - p[2] == pytest.approx(0.012)
            assert mug_scene.distance(name, p) < 0  # G is inside the wall (boxes meet at seams)
            gap = m.wall / 2 + 0.003
            assert mug_scene.distance(name, p + gap * x) > 0  # outside the wall
            assert mug_scene.distance(name, p - gap * x) > 0  # inside the cup
            # Opened to the suggested width, the inner finger (15 mm thick) stays clear of the far wall.
            inner_back = np.linalg.norm(p[:2]) - m.rim_grasp_opening / 2 - 0.015
            assert inner_back > -(m.radius - m.wall) + 0.01
        assert m.rim_grasp_opening < WSG_FULL_OPEN


def test_mug_hangs_on_the_peg_without_penetration():
    for s, split in itertools.product(range(3), SPLITS):
        m, h = Mug.sample(s, split), Hanger.sample(s, split)
        X_OM = h.X_O_mug_hang(m)
        scene = Scene({"hanger": h, "mug": m}, {"hanger": np.eye(4), "mug": X_OM})
        pairs = scene.query.ComputeSignedDistancePairwiseClosestPoints(0.05)
        gaps = [
            p.distance
            for p in pairs
            if {
                scene.plant.GetBodyFromFrameId(scene.inspector.GetFrameId(g)).name()
                for g in (p.id_A, p.id_B)
            }
            == {"hanger", "mug"}
        ]
        assert gaps and min(gaps) > 0.002, (s, split, min(gaps))
        # The peg's axis runs through the hole's centre along the hole's axis.
        X_OP = h.X_OP
        X_OHole = X_OM @ m.X_OH
        assert np.allclose(X_OHole[:3, 2], X_OP[:3, 2], atol=1e-12)
        offset = np.linalg.inv(X_OP) @ X_OHole[:, 3]
        assert np.allclose(offset[:2], 0, atol=1e-12) and 0 < offset[2] < h.peg_length
        # Mug body clear of the post, its up axis tilted by the peg angle.
        assert np.degrees(np.arccos(X_OM[2, 2])) == pytest.approx(np.degrees(h.peg_angle))


def test_hanger_peg_frame_and_tip():
    h = Hanger.sample(4)
    scene = Scene({"hanger": h})
    X_OP = h.X_OP
    assert np.array_equal(h.X_HP, X_OP)
    z = X_OP[:3, 2]
    assert np.arcsin(z[2]) == pytest.approx(h.peg_angle)
    assert X_OP[2, 0] > 0  # x_P points up
    tip = h.p_O_peg_tip
    assert np.allclose(tip, X_OP[:3, 3] + h.peg_length * z)
    assert scene.distance("hanger", tip - 0.002 * z) < 0
    assert scene.distance("hanger", tip + 0.002 * z) == pytest.approx(0.002, abs=1e-4)
    post_top = np.array([*h.post_xy, h.base_thickness + h.post_height])
    assert scene.distance("hanger", post_top + [0, 0, 0.003]) == pytest.approx(0.003, abs=1e-4)
    assert h.spatial_inertia().get_com()[2] < h.base_thickness + 0.05  # heavy base


def test_bottle_cap_grasps_and_sizes():
    bottles = [Bottle.sample(s, split) for split in SPLITS for s in range(3)]
    scene = Scene({f"b{k}": b for k, b in enumerate(bottles)})
    for k, b in enumerate(bottles):
        assert 0.02 <= 2 * b.cap_radius <= 0.04
        assert 0.2 <= b.mass <= 0.4
        assert 2 * b.body_radius < WSG_FULL_OPEN
        for yaw in (0.0, 1.1, 2.9):
            X_OG = b.cap_grasp(yaw)
            p, x = X_OG[:3, 3], X_OG[:3, 0]
            assert np.allclose(X_OG[:3, 2], [0, 0, -1])
            assert np.allclose(x, [np.cos(yaw), np.sin(yaw), 0])
            assert scene.distance(f"b{k}", p) == pytest.approx(
                -min(b.cap_radius, b.cap_height / 2), abs=1e-3
            )
            assert scene.distance(f"b{k}", p + (b.cap_radius + 0.003) * x) > 0.002
            assert scene.distance(f"b{k}", p - (b.cap_radius + 0.003) * x) > 0.002
        assert b.cap_grasp_poses(4).shape == (4, 4, 4)
        assert np.allclose(b.X_O_bottom, np.eye(4))
        assert scene.distance(f"b{k}", [0, 0, -0.002]) == pytest.approx(0.002, abs=1e-4)
        assert scene.distance(f"b{k}", [0, 0, b.height + 0.002]) == pytest.approx(0.002, abs=1e-4)


def test_tray_surface_and_inner_extent():
    t = Tray.sample(2)
    scene = Scene({"tray": t})
    top = t.X_OS[:3, 3]
    assert top[2] == pytest.approx(t.plate_thickness)
    assert scene.distance("tray", top + [0, 0, 0.004]) == pytest.approx(0.004, abs=1e-4)
    assert scene.distance("tray", top - [0, 0, 0.002]) < 0
    hx, hy = t.inner_half_extents
    assert scene.distance("tray", top + [hx - 0.003, 0, 0.01]) == pytest.approx(0.003, abs=1e-4)
    assert scene.distance("tray", top + [hx + t.rim_thickness / 2, 0, t.rim_height / 2]) < 0
    assert t.contains_xy([hx - 0.01, hy - 0.01, 0]) and not t.contains_xy([hx + 0.001, 0, 0])
    assert Bottle.sample(0).body_radius * 2 < 2 * min(hx, hy)


def test_clutter_kinds_and_colours():
    items = [ClutterItem.sample(s) for s in range(12)]
    assert {c.kind for c in items} == {"box", "can", "sphere"}
    assert len({c.rgba for c in items}) == len(items)
    for kind in ("box", "can", "sphere"):
        c = ClutterItem.sample(3, kind=kind)
        assert c.kind == kind
        density = c.mass / c.parts()[0].volume()
        assert 250 <= density <= 500
    with pytest.raises(ValueError, match="ClutterItem.dims"):
        ClutterItem(kind="can", dims=(0.03,))


def test_model_file_objects(tmp_path):
    mug = Mug.sample(1)
    sdf = mug.write_sdf(tmp_path / "my_mug.sdf", "my_mug")
    obj_path = tmp_path / "cube.obj"
    v = [(x, y, z) for x in (-0.02, 0.02) for y in (-0.02, 0.02) for z in (-0.02, 0.02)]
    faces = [(1, 3, 4, 2), (5, 6, 8, 7), (1, 2, 6, 5), (3, 7, 8, 4), (1, 5, 7, 3), (2, 4, 8, 6)]
    lines = [f"v {x} {y} {z}" for x, y, z in v]
    for d, c, b, a in faces:  # wound so that normals point outwards
        lines += [f"f {a} {b} {c}", f"f {a} {c} {d}"]
    obj_path.write_text("\n".join(lines) + "\n")

    plant = MultibodyPlant(0.0)
    from_sdf = ModelFileObject(str(sdf))
    i1 = from_sdf.add_to_plant(plant)
    i2 = from_sdf.add_to_plant(plant, "second_mug")  # the same file twice
    i3 = ModelFileObject(str(obj_path), mass=0.15, rgba=(1, 0, 0, 1)).add_to_plant(plant, "cube")
    i4 = ModelFileObject(str(obj_path)).add_to_plant(plant, "cube_default")
    i5 = ModelFileObject("package://manip_system/robots/wsg_50_primitive.sdf").add_to_plant(
        plant, "g"
    )
    plant.Finalize()
    ctx = plant.CreateDefaultContext()
    assert plant.GetModelInstanceName(i1) == "my_mug"
    assert plant.GetModelInstanceName(i2) == "second_mug"
    assert plant.GetBodyByName("mug", i2).get_mass(ctx) == pytest.approx(mug.mass)
    cube = plant.GetBodyByName("body", i3)
    assert cube.get_mass(ctx) == pytest.approx(0.15)
    I = cube.CalcSpatialInertiaInBodyFrame(ctx).CalcRotationalInertia().CopyToFullMatrix3()
    assert I[0, 0] == pytest.approx(0.15 * (0.04**2 + 0.04**2) / 12, rel=1e-6)
    assert plant.GetBodyByName("body", i4).get_mass(ctx) == pytest.approx(500 * 0.04**3)
    assert plant.HasBodyNamed("left_finger", i5)
    assert ModelFileObject(str(obj_path)).is_mesh and not from_sdf.is_mesh

    missing = tmp_path / "nowhere" / "ghost_mug.sdf"
    with pytest.raises(FileNotFoundError, match="ghost_mug.sdf"):
        ModelFileObject(str(missing))
    with pytest.raises(FileNotFoundError, match="no_such_pkg"):
        ModelFileObject("package://no_such_pkg/x.sdf")
    bad = tmp_path / "notes.txt"
    bad.write_text("hello")
    with pytest.raises(ValueError, match="notes.txt"):
        ModelFileObject(str(bad))
    with pytest.raises(ValueError, match="mass"):
        ModelFileObject(str(obj_path), mass=-1.0)
    inside_out = tmp_path / "inside_out.obj"
    flipped = [
        ln if not ln.startswith("f ") else "f " + " ".join(ln.split()[:0:-1]) for ln in lines
    ]
    inside_out.write_text("\n".join(flipped) + "\n")
    with pytest.raises(ValueError, match="inside_out.obj"):
        ModelFileObject(str(inside_out)).add_to_plant(MultibodyPlant(0.0))
    assert dataclasses.replace(from_sdf).params()["path"] == str(sdf)


@pytest.mark.slow
def test_mug_released_at_hang_pose_hangs_on_the_peg():
    """Released at X_O_mug_hang, the mug drops onto the peg and, 3 s later, still hangs on it
    (it may still swing a little), touching the hanger and not the table."""
    from pydrake.systems.analysis import Simulator

    m, h = Mug.sample(1), Hanger.sample(1)
    builder = DiagramBuilder()
    plant, scene_graph = table_world(builder)
    m.add_to_plant(plant, "mug")
    h.add_to_plant(plant, "hanger")
    plant.Finalize()
    sim = Simulator(builder.Build())
    pc = plant.GetMyMutableContextFromRoot(sim.get_mutable_context())
    plant.SetFreeBodyPose(pc, plant.GetBodyByName("hanger"), RigidTransform())
    plant.SetFreeBodyPose(pc, plant.GetBodyByName("mug"), RigidTransform(h.X_O_mug_hang(m)))
    sim.AdvanceTo(3.0)
    X_WM = plant.EvalBodyPoseInWorld(pc, plant.GetBodyByName("mug")).GetAsMatrix4()
    drop = h.X_O_mug_hang(m)[2, 3] - X_WM[2, 3]
    assert 0.0 < drop < 0.08, drop  # it fell onto the peg, not to the table
    # Still threaded: the hole's centre is within a hole's size of the peg's axis.
    p_P = (np.linalg.inv(h.X_OP) @ X_WM @ m.X_OH)[:3, 3]
    assert np.hypot(p_P[0], p_P[1]) < m.hole_width and 0 < p_P[2] < h.peg_length
    contacts = plant.get_contact_results_output_port().Eval(pc)
    inspector = scene_graph.model_inspector()

    def body_of(g):
        return plant.GetBodyFromFrameId(inspector.GetFrameId(g)).name()

    pairs = [
        {
            body_of(contacts.hydroelastic_contact_info(i).contact_surface().id_M()),
            body_of(contacts.hydroelastic_contact_info(i).contact_surface().id_N()),
        }
        for i in range(contacts.num_hydroelastic_contacts())
    ] + [
        {
            plant.get_body(contacts.point_pair_contact_info(i).bodyA_index()).name(),
            plant.get_body(contacts.point_pair_contact_info(i).bodyB_index()).name(),
        }
        for i in range(contacts.num_point_pair_contacts())
    ]
    partners = set().union(*(p - {"mug"} for p in pairs if "mug" in p))
    assert partners == {"hanger"}, pairs  # on the peg; not on the table (the world body)
