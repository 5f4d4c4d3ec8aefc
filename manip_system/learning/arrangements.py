"""Refining release candidates on the demonstrations' arrangements (held object against fixture).

A release pose follows from two things a sampled candidate may get a little or badly wrong: how
the object sits in the gripper (the grasp cloud O_e) and where the fixture is (the scene). Each
place demonstration d shows one right *arrangement*: the held object's points ``H_d`` (the grasp
cloud beyond the finger pads) and the fixture's points ``F_d`` (the scene points within
``fixture_radius`` of the held object at the demonstrated release), both in that demonstration's
gripper frame G_d. A candidate X_WG is refined against the arrangements:

1. each demonstration's held object is registered to the one held now, in G: ``T_d`` takes G_d's
   points onto the current grasp (symmetric trimmed ICP from ``turns`` starting turns about z_G,
   once per call; the demonstration's points near its fixture, the part that meets it, weigh 1
   and the rest ``far_weight``, so that a mug of another size still lands handle on handle). A
   demonstration whose object meets its fixture end-on (most fixture points lie beyond the
   object's far end, the way from the rest of it to the part that meets: a bottle's base on a
   tray's plate) is then also slid along that way to put its far end on the current one's
   (:func:`match_far_end`): a side wall slides along itself at no cost, so the registration alone
   left a bottle 2-3 cm longer than the demonstrated ones that far into the plate. A round object
   met end-on is first turned to put the demonstration's fitted axis on the current one's
   (:func:`cylinder_axis`, :func:`align_axis`): a demonstrated bottle registered onto a wider one
   tilted up to 15 degrees off its axis. Any other
   registration is finished on the demonstration's *local* held part alone, its points within
   ``local_radius`` of the fixture (:func:`register_local`): a mug's body of another size turns
   the whole-object fit a few degrees about the handle that hangs it. A round one is then turned
   so that the demonstration's fitted body axis and handle direction land on the current ones
   (:mod:`~manip_system.learning.round_body`): on 12 held-out all-combined mugs and the ten
   demonstrations, this took the handle hole's axis from a median 4.1 (90th percentile 13.5)
   degrees off to 0.7 (1.5);
2. the arrangement is put where the candidate puts the held object (``A = X_WG · T_d``), an
   end-on one slid along the object's axis to where its fixture fits best (:func:`slide_end_on`:
   on raised trays the sampled releases stood the bottle up to 7 cm through the plate), and its
   fixture points are aligned to the scene by trimmed ICP (coarse, then fine), which moves the
   whole arrangement, object and all, onto the fixture that is really there; then a few fine
   steps on the local fixture part alone, its points within ``local_radius`` of the contact part
   (:func:`align_local`): where a hanger's peg leaves its post at another angle than in the
   demonstration, the whole fixture's fit settles between post and peg, the release degrees off
   the peg it is threaded on;
3. the release is then ``A · T_d⁻¹``: the current object where the demonstration's was, relative
   to the fixture. Each candidate is aligned this way to the ``keep`` demonstrations that fit it
   best after a few steps, and the releases that agree with the best-fitting one (within
   ``agree_shift`` / ``agree_turn``) are averaged: each registration is a few degrees off alone.
   So are, last, the refined candidates that agree with one another: each is another estimate of
   the same release, from another start (on 40 held-out all-combined mug scenes, 0.70 top-1 within
   1 cm and 5 degrees without, 0.775 with);
4. a round held body whose demonstrations hung it on a thin round fixture (a mug's handle on a
   peg) is threaded on the scene's peg (:mod:`~manip_system.learning.peg`): turned onto the peg
   fitted there and slid along it to the demonstrated clearance from its root. With the bodies'
   handles aligned in step 1, this took the shipped mug's all-combined top-1 on those 40 scenes
   from 0.775 to 0.90 (0.80 with the handles alone), the default split's staying 1.00.

The fit's residual (the whole fixture's mean squared distance to the scene, each point capped at
``trim``, plus the whole registration's, both before the local steps) ranks the candidates. A
correction larger than ``max_shift`` / ``max_turn`` is not trusted: that candidate keeps its pose and counts as fitting worst. Everything
is rigid and in the clouds' own frames, so the refinement keeps the model's bi-equivariance:
moving the scene moves the refined releases, turning the grasp turns them. It also keeps its
blindness to gravity: a thin tray's plate fits the same from either side, so a release mirrored
under it (which the model proposes on raised, tilted trays) fits as well as the right one.

Numpy and scipy only; the arrangements travel in the checkpoint (:meth:`DemoArrangements.state`).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import torch
from scipy.spatial import cKDTree

from manip_system.core.config import require_positive
from manip_system.core.rotations import rotated_about_point, rotation_onto
from manip_system.learning.peg import Line, root_clearance, thin_axis, threaded
from manip_system.learning.refine import (
    Refined,
    config_from_state,
    config_tensor,
    consensus_pose,
    pose_distance,
    to_G,
    voxel_thin,
)
from manip_system.learning.round_body import (
    RoundBody,
    fit_cylinder,
    radial,
    round_body,
    turned_onto,
)

_KEYS = ("held", "held_offsets", "fixture", "fixture_offsets", "config")
_INT_FIELDS = ("iterations", "min_points", "turns", "max_points", "keep")
_CONFIG_ORDER = ("held_margin", "held_slack", "fixture_radius", "trim", "coarse_trim", "iterations", "min_points",
                 "max_shift", "max_turn", "voxel", "turns", "max_points", "keep", "agree_shift", "agree_turn",
                 "contact_radius", "far_weight")
#: Alignment steps from every start before the best few (``_KEEP`` starting turns of a registration,
#: ``keep`` demonstrations of a candidate) go on to the end.
_SCREEN_STEPS, _KEEP = 4, 3
#: A registration's starts are screened on every ``_SCREEN_STRIDE``-th point.
_SCREEN_STRIDE = 3
#: A round object met end-on has its axis fitted on the far part of it, this fraction of its length
#: (a bottle's body, not its neck and cap), and the fit is used where its points lie within
#: ``AXIS_RMS`` [m] (root mean square) of the fitted cylinder.
AXIS_PART, AXIS_RMS = 0.5, 0.003
#: Slides of an end-on arrangement are scored on every ``_SLIDE_STRIDE``-th fixture point.
_SLIDE_STRIDE = 6
#: An object's far end along a direction: this quantile of its points' projections (robust to a few
#: stray points).
FAR_END_QUANTILE = 0.98
#: Fixture points this far short of the held object's far end still count as beyond it [m].
END_MARGIN = 0.005


@dataclass(frozen=True)
class ArrangementConfig:
    """Settings of the arrangements and of the alignments.

    Attributes:
        held_margin: grasp-cloud points more than this beyond the finger pads along +z_G are the
            held object's [m] (nearer ones are the fingers', the same in every grasp).
        held_slack: a demonstration's held object is cut this much further out [m], so that its
            cut edge does not pin the registration to the current one's, both at the same depth in
            G whatever the grasp: the object's own shape (a bottle's base, a mug's handle) does.
        fixture_radius: scene points within this of the held object at the release form the
            fixture [m].
        trim: point pairs farther apart than this are left out of the fine alignment steps; the
            residual caps each point's distance here [m].
        coarse_trim: the same for the first, coarse steps [m].
        iterations: most alignment steps of a registration or fixture alignment, the first third
            coarse (it stops earlier once no start moves by 1e-6 and no finer cut-off is to come).
        min_points: fewest points (and pairs) an alignment needs.
        max_shift, max_turn: largest trusted correction of a candidate [m], [rad].
        voxel: arrangements are thinned to one point per voxel of this size [m] (0: not thinned).
        turns: starting turns about z_G for registering the held objects.
        max_points: a thinned cloud with more points keeps this many, evenly spaced in its order.
        keep: demonstrations each candidate is aligned to the end against (the best-fitting after
            a few steps against all).
        agree_shift, agree_turn: the refined poses from those demonstrations within these of the
            best-fitting one [m], [rad] are averaged into the refined candidate.
        contact_radius: a demonstration's held points within this of its fixture are the
            contact part, weighted 1 in the registration [m].
        far_weight: the weight of its other held points (1: all alike).
        end_on_fraction: a demonstration with at least this fraction of its fixture points beyond
            its held object's far end meets the fixture end-on (:attr:`DemoArrangements.far_ends`;
            above 1: none does, the far ends are never matched).
        local_radius: a demonstration's fixture points within this of its contact part, and its
            held points within this of its fixture, form the local parts where the two meet (a
            peg's stretch through a mug's handle, and that part of the handle) [m].
        local_steps: fine alignment steps on the local parts alone, after each registration and
            each fixture alignment (0: none; see :func:`refine_releases`).
        end_slide: an end-on arrangement is first slid along the way its object meets the
            fixture, to the best fit within this much either way [m] (:func:`slide_end_on`; 0:
            not slid).
        end_slide_step: the spacing of the slides tried [m].
    """

    held_margin: float = 0.02
    held_slack: float = 0.015
    fixture_radius: float = 0.06
    trim: float = 0.008
    coarse_trim: float = 0.025
    iterations: int = 20
    min_points: int = 30
    max_shift: float = 0.08
    max_turn: float = 0.8
    voxel: float = 0.004
    turns: int = 12
    max_points: int = 400
    keep: int = 5
    agree_shift: float = 0.01
    agree_turn: float = 0.15
    contact_radius: float = 0.02
    far_weight: float = 0.1
    # Not stored in checkpoints (they came after the shipped ones): their defaults apply on load.
    end_on_fraction: float = 0.5
    local_radius: float = 0.03
    local_steps: int = 10
    end_slide: float = 0.07
    end_slide_step: float = 0.01

    def __post_init__(self) -> None:
        require_positive(self, "held_margin", "held_slack", "fixture_radius", "trim", "coarse_trim", "max_shift", "max_turn",
                         "agree_shift", "agree_turn", "contact_radius", "far_weight", "end_on_fraction",
                         "local_radius", "end_slide_step")
        for name in ("voxel", "end_slide"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"ArrangementConfig.{name} must be >= 0, got {getattr(self, name)!r}")
        for name, lo in [(n, 1) for n in _INT_FIELDS] + [("local_steps", 0)]:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise ValueError(f"ArrangementConfig.{name} must be an integer >= {lo}, got {v!r}")


def _ragged(parts: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    offsets = np.concatenate([[0], np.cumsum([len(p) for p in parts])]).astype(np.int64)
    return (np.concatenate(parts) if parts else np.zeros((0, 3))), offsets


def _check_ragged(points: np.ndarray, offsets: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(points, dtype=np.float64)
    o = np.asarray(offsets, dtype=np.int64)
    if p.ndim != 2 or p.shape[1] != 3 or not np.all(np.isfinite(p)):
        raise ValueError(f"DemoArrangements.{name} must be finite [P, 3], got shape {p.shape}")
    if o.ndim != 1 or len(o) < 2 or o[0] != 0 or o[-1] != len(p) or np.any(np.diff(o) < 0):
        raise ValueError(f"DemoArrangements.{name}_offsets must run from 0 to {len(p)} without decreasing, "
                         f"got {o.tolist()}")
    return p, o


@dataclass(frozen=True)
class DemoArrangements:
    """The arrangements of D place demonstrations, each in its own gripper frame G_d.

    Attributes:
        held: ``[P, 3]`` held-object points [m], the demonstrations' one after the other.
        held_offsets: ``[D + 1]``: demonstration d's are ``held[held_offsets[d]:held_offsets[d + 1]]``.
        fixture: ``[Q, 3]`` fixture points [m], likewise.
        fixture_offsets: ``[D + 1]``.
        config: how they were cut and how candidates are aligned to them.
    """

    held: np.ndarray
    held_offsets: np.ndarray
    fixture: np.ndarray
    fixture_offsets: np.ndarray
    config: ArrangementConfig = ArrangementConfig()

    def __post_init__(self) -> None:
        h, ho = _check_ragged(self.held, self.held_offsets, "held")
        f, fo = _check_ragged(self.fixture, self.fixture_offsets, "fixture")
        if len(ho) != len(fo):
            raise ValueError(f"DemoArrangements: {len(ho) - 1} held objects but {len(fo) - 1} fixtures")
        for name, value in (("held", h), ("held_offsets", ho), ("fixture", f), ("fixture_offsets", fo)):
            object.__setattr__(self, name, value)

    def __len__(self) -> int:
        return len(self.held_offsets) - 1

    def held_points(self, d: int) -> np.ndarray:
        """``[M_d, 3]`` held-object points of demonstration ``d`` in G_d."""
        return self.held[self.held_offsets[d]:self.held_offsets[d + 1]]

    def fixture_points(self, d: int) -> np.ndarray:
        """``[N_d, 3]`` fixture points of demonstration ``d`` in G_d."""
        return self.fixture[self.fixture_offsets[d]:self.fixture_offsets[d + 1]]

    @cached_property
    def _held_to_fixture(self) -> list[np.ndarray]:
        """Per demonstration, ``[M_d]`` distance of each held point to its fixture [m]."""
        return [cKDTree(self.fixture_points(d)).query(self.held_points(d))[0] for d in range(len(self))]

    @cached_property
    def contact_parts(self) -> list[np.ndarray]:
        """Per demonstration, ``[M_d]`` bool: its held points within ``contact_radius`` of its
        fixture, the part that meets it (a mug's handle, a bottle's base). Computed once per instance."""
        return [dist < self.config.contact_radius for dist in self._held_to_fixture]

    @cached_property
    def local_parts(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per demonstration, ``([M_d], [N_d])`` bool: its held points within ``local_radius`` of
        its fixture and its fixture points within ``local_radius`` of the contact part
        (:attr:`contact_parts`), where the two meet. The rest of a fixture of another instance (a
        hanger's post, its peg at another angle) pulls a whole-fixture alignment a few degrees off
        the part the release depends on; the same holds for a held object of another size."""
        r = self.config.local_radius
        out = []
        for d, (contact, dist) in enumerate(zip(self.contact_parts, self._held_to_fixture)):
            held, fixture = self.held_points(d), self.fixture_points(d)
            near_contact = (cKDTree(held[contact]).query(fixture)[0] < r) if contact.any() else np.zeros(len(fixture), bool)
            out.append((dist < r, near_contact))
        return out

    @cached_property
    def contact_weights(self) -> list[np.ndarray]:
        """Per demonstration, ``[M_d]`` registration weights of its held points: 1 on the contact
        part (:attr:`contact_parts`), ``far_weight`` elsewhere. Where the object meets the fixture
        decides the release; the rest of an instance of another size would pull that part off."""
        return [np.where(c, 1.0, self.config.far_weight) for c in self.contact_parts]

    @cached_property
    def far_ends(self) -> list[np.ndarray | None]:
        """Per demonstration, the unit direction in G_d from its held object's centroid to the
        contact part's (:attr:`contact_parts`) where the object meets its fixture end-on, else
        None. End-on: at least ``end_on_fraction`` of the fixture points lie beyond the far end
        along it (past :data:`FAR_END_QUANTILE` of the held points, less :data:`END_MARGIN`). In
        the shipped demonstrations 0.71-0.91 for a bottle's base on the tray, 0.00-0.20 for a
        mug's handle round the peg, which passes inside the handle."""
        out: list[np.ndarray | None] = []
        for d, contact in enumerate(self.contact_parts):
            held, fixture = self.held_points(d), self.fixture_points(d)
            if contact.all() or not contact.any():
                out.append(None)
                continue
            u = held[contact].mean(axis=0) - held.mean(axis=0)
            if np.linalg.norm(u) < 1e-6:
                out.append(None)
                continue
            u = u / np.linalg.norm(u)
            end = np.quantile(held @ u, FAR_END_QUANTILE)
            out.append(u if np.mean(fixture @ u > end - END_MARGIN) >= self.config.end_on_fraction else None)
        return out

    @cached_property
    def stands(self) -> bool:
        """Whether most demonstrations' held objects meet their fixture end-on (:attr:`far_ends`):
        the object stands on it, as a bottle on the tray, and a release mirrored under the fixture
        is that release turned over (a mug hangs on the peg: no such mirror)."""
        return 2 * sum(u is not None for u in self.far_ends) > len(self.far_ends)

    @cached_property
    def axes(self) -> list[np.ndarray | None]:
        """Per demonstration, its held object's axis in G_d (:func:`cylinder_axis`, pointing the
        way of :attr:`far_ends`) where it meets the fixture end-on and is round, else None."""
        return [None if u is None else cylinder_axis(self.held_points(d), u)
                for d, u in enumerate(self.far_ends)]

    @cached_property
    def bodies(self) -> list[RoundBody | None]:
        """Per demonstration, its held object's round body in G_d (:func:`~.round_body.round_body`:
        axis and, where one stands out, a handle's direction) where it does not meet the fixture
        end-on (:attr:`far_ends`) and is round, else None."""
        return [round_body(self.held_points(d)) if u is None else None for d, u in enumerate(self.far_ends)]

    @cached_property
    def pegs(self) -> list[Line | None]:
        """Per demonstration with a round held body (:attr:`bodies`), the thin round fixture part it
        hangs on, in G_d (:func:`~.peg.thin_axis` of its local fixture part, :attr:`local_parts`:
        a hanger's peg through the handle), else None."""
        return [None if b is None else thin_axis(self.fixture_points(d)[self.local_parts[d][1]])
                for d, b in enumerate(self.bodies)]

    @cached_property
    def peg_clearance(self) -> float | None:
        """The median over the demonstrations with a peg (:attr:`pegs`) of how far its root lay
        beyond the held body's surface (:func:`~.peg.root_clearance`) [m], or None."""
        found = [root_clearance(self.fixture_points(d), peg, self.bodies[d].centre, self.bodies[d].radius)
                 for d, peg in enumerate(self.pegs) if peg is not None]
        values = [f[0] for f in found if f is not None]
        return float(np.median(values)) if values else None

    def state(self) -> dict[str, torch.Tensor]:
        """Plain tensors for a checkpoint (see :meth:`from_state`)."""
        return {
            "held": torch.as_tensor(self.held, dtype=torch.float32),
            "held_offsets": torch.as_tensor(self.held_offsets, dtype=torch.int64),
            "fixture": torch.as_tensor(self.fixture, dtype=torch.float32),
            "fixture_offsets": torch.as_tensor(self.fixture_offsets, dtype=torch.int64),
            "config": config_tensor(self.config, _CONFIG_ORDER),
        }

    @classmethod
    def from_state(cls, state: dict) -> DemoArrangements:
        """Rebuild from :meth:`state`; a ValueError names what is missing or malformed."""
        config = config_from_state(state, _KEYS, "arrangements", ArrangementConfig, _CONFIG_ORDER, _INT_FIELDS)
        return cls(
            held=torch.as_tensor(state["held"]).double().numpy(),
            held_offsets=torch.as_tensor(state["held_offsets"]).numpy(),
            fixture=torch.as_tensor(state["fixture"]).double().numpy(),
            fixture_offsets=torch.as_tensor(state["fixture_offsets"]).numpy(),
            config=config,
        )


def is_arrangements_state(state: object) -> bool:
    """Whether a checkpoint's stored geometry is arrangements (place) rather than patches (pick)."""
    return isinstance(state, dict) and "fixture" in state


def _thin(xyz: np.ndarray, config: ArrangementConfig) -> np.ndarray:
    """``xyz`` thinned to one point per voxel, then to at most ``max_points`` evenly spaced."""
    xyz = voxel_thin(xyz, config.voxel)
    if len(xyz) > config.max_points:
        xyz = xyz[np.linspace(0, len(xyz) - 1, config.max_points).round().astype(np.int64)]
    return xyz


def held_points(grasp_xyz_G: np.ndarray, config: ArrangementConfig, *, demonstrated: bool = False) -> np.ndarray:
    """The held object's points of a grasp cloud in G, thinned: those beyond
    :attr:`ArrangementConfig.held_margin` (plus ``held_slack`` for a ``demonstrated`` one)."""
    xyz = np.asarray(grasp_xyz_G, dtype=np.float64).reshape(-1, 3)
    margin = config.held_margin + (config.held_slack if demonstrated else 0.0)
    return _thin(xyz[xyz[:, 2] > margin], config)


def build_arrangements(demos, config: ArrangementConfig | None = None) -> DemoArrangements:
    """Cut the arrangement of every place demonstration (``demo.place``: its scene cloud in W, its
    grasp cloud in G and its demonstrated X_WG). A demonstration with fewer than ``min_points``
    held or fixture points gives none.

    Raises:
        ValueError: no demonstration gives an arrangement.
    """
    config = config or ArrangementConfig()
    demos = list(demos)
    held, fixture = [], []
    for demo in demos:
        s = demo.stage("place")
        X = np.asarray(s.X_WG, dtype=np.float64)
        h = held_points(s.grasp.xyz, config, demonstrated=True)
        if len(h) < config.min_points:
            continue
        scene_G = to_G(X, np.asarray(s.scene.xyz, dtype=np.float64))
        dist, _ = cKDTree(held_points(s.grasp.xyz, config)).query(scene_G, distance_upper_bound=config.fixture_radius)
        f = _thin(scene_G[np.isfinite(dist)], config)
        if len(f) < config.min_points:
            continue
        held.append(h)
        fixture.append(f)
    if not held:
        raise ValueError(f"none of {len(demos)} demonstrations has {config.min_points} held-object and fixture "
                         f"points at its place pose")
    h, ho = _ragged(held)
    f, fo = _ragged(fixture)
    return DemoArrangements(h, ho, f, fo, config)


def _kabsch_batch(A: np.ndarray, B: np.ndarray, w: np.ndarray) -> np.ndarray:
    """``[S, 4, 4]`` rigid T_s minimising ``Σ_i w_si |T_s·a_si − b_si|²`` (``A``, ``B`` [S, N, 3],
    weights ``w`` [S, N] with a positive sum in every row)."""
    ws = w.sum(axis=1)[:, None]
    ca = (w[:, None, :] @ A)[:, 0] / ws
    cb = (w[:, None, :] @ B)[:, 0] / ws
    H = np.transpose((A - ca[:, None]) * w[..., None], (0, 2, 1)) @ (B - cb[:, None])
    U, _, Vt = np.linalg.svd(H)
    V, Ut = np.transpose(Vt, (0, 2, 1)), np.transpose(U, (0, 2, 1))
    D = np.tile(np.eye(3), (len(A), 1, 1))
    D[:, 2, 2] = np.sign(np.linalg.det(V @ Ut))
    T = np.tile(np.eye(4), (len(A), 1, 1))
    T[:, :3, :3] = V @ D @ Ut
    T[:, :3, 3] = cb - (T[:, :3, :3] @ ca[..., None])[..., 0]
    return T


def _apply(T: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """``[S, N, 3]``: the points ``xyz [N, 3]`` moved by each ``T [S, 4, 4]``."""
    return xyz @ np.transpose(T[:, :3, :3], (0, 2, 1)) + T[:, None, :3, 3]


def _align(src: np.ndarray, tree: cKDTree, T: np.ndarray, trims: list[float], *, src_tree: cKDTree | None = None,
           back: np.ndarray | None = None, weights: np.ndarray | None = None,
           min_points: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Trimmed point-to-point ICP of ``src [N, 3]`` onto the points of ``tree``, from each of the
    starts ``T [S, 4, 4]`` at once, one step per entry of ``trims`` (that step's pair cut-off).

    With ``back`` (target points that must be matched too) and ``src_tree`` (a tree of ``src``),
    each step also pairs every point of ``back`` with its nearest moved source point: a symmetric
    registration. ``weights [N]`` weigh the source points' pairs (default: all 1). Returns
    (T [S, 4, 4], residual [S]): the weighted mean squared distance of the source points to the
    target, each capped at the last trim, plus the mean of ``back``'s to the source; inf for a
    start with fewer than ``min_points`` pairs.
    """
    target = tree.data
    S, N = len(T), len(src)
    ws = np.ones(N) if weights is None else np.asarray(weights, dtype=np.float64)
    both = back is not None and len(back) > 0 and src_tree is not None
    dead = np.zeros(S, dtype=bool)

    def pairs(T: np.ndarray, trim: float):
        d1, i1 = tree.query(_apply(T, src).reshape(-1, 3), distance_upper_bound=trim)
        d1, i1 = d1.reshape(S, N), i1.reshape(S, N)
        if not both:
            return d1, i1, None, None
        inv = np.linalg.inv(T)  # nearest moved source point of b = nearest source point of T⁻¹·b
        d2, i2 = src_tree.query(_apply(inv, back).reshape(-1, 3), distance_upper_bound=trim)
        return d1, i1, d2.reshape(S, -1), i2.reshape(S, -1)

    for step, trim in enumerate(trims):
        d1, i1, d2, i2 = pairs(T, trim)
        w1 = np.isfinite(d1)
        A, B, w = np.broadcast_to(src, (S, N, 3)), target[np.minimum(i1, len(target) - 1)], w1
        count = w1.sum(axis=1)
        w = w1 * ws
        if both:
            w2 = np.isfinite(d2)
            A = np.concatenate([A, src[np.minimum(i2, N - 1)]], axis=1)
            B = np.concatenate([B, np.broadcast_to(back, (S,) + back.shape)], axis=1)
            w = np.concatenate([w, w2], axis=1)
            count = count + w2.sum(axis=1)
        dead |= (count < min_points) | (w.sum(axis=1) <= 0)
        w = np.where(dead[:, None], 1.0, w.astype(np.float64))  # dead starts: any rigid fit, discarded
        new = _kabsch_batch(A, B, w)
        still = np.abs(new - T).max() < 1e-6
        T = new
        if still and all(t == trim for t in trims[step + 1:]):  # converged, and no finer cut-off to come
            break
    trim = trims[-1] if trims else np.inf
    d1, _, d2, _ = pairs(T, trim)
    residual = (np.minimum(d1, trim) ** 2) @ ws / ws.sum()
    if both:
        residual = residual + np.mean(np.minimum(d2, trim) ** 2, axis=1)
    return T, np.where(dead, np.inf, residual)


def _schedule(cfg: ArrangementConfig, steps: int, start: int = 0) -> list[float]:
    """The pair cut-offs of alignment steps ``start .. start + steps``: coarse for the first third
    of :attr:`ArrangementConfig.iterations`, then fine."""
    coarse = max(1, cfg.iterations // 3)
    return [cfg.coarse_trim if i < coarse else cfg.trim for i in range(start, start + steps)]


def _rot_z(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((len(a), 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, -s, s, c, 1.0
    return R


def register_held(held_d: np.ndarray, held_now: np.ndarray, cfg: ArrangementConfig,
                  weights: np.ndarray | None = None, *, tree: cKDTree | None = None) -> tuple[np.ndarray, float]:
    """``T`` [4, 4] in G taking a demonstration's held-object points onto the current ones, and the
    fit's residual [m²]: the best of symmetric trimmed ICP runs started from ``cfg.turns`` turns
    about z_G (centroid onto centroid). The current points beyond twice ``held_slack`` past the
    cut must be matched as well as the demonstration's: so the object's far end (a bottle's base)
    pins how deep it is held. ``tree``: a tree of ``held_now``, to share between registrations."""
    tree = cKDTree(held_now) if tree is None else tree
    back = held_now[held_now[:, 2] > cfg.held_margin + 2 * cfg.held_slack]
    weights = np.ones(len(held_d)) if weights is None else np.asarray(weights, dtype=np.float64)
    T = np.tile(np.eye(4), (cfg.turns, 1, 1))
    T[:, :3, :3] = _rot_z(np.arange(cfg.turns) * (2 * np.pi / cfg.turns))
    T[:, :3, 3] = held_now.mean(axis=0) - T[:, :3, :3] @ held_d.mean(axis=0)
    # every start screened on a third of the points, the best few aligned to the end on all
    s = slice(None, None, _SCREEN_STRIDE)
    T, r = _align(held_d[s], tree, T, _schedule(cfg, _SCREEN_STEPS), src_tree=cKDTree(held_d[s]), back=back[s],
                  weights=weights[s], min_points=max(1, cfg.min_points // _SCREEN_STRIDE))
    keep = np.argsort(r, kind="stable")[:_KEEP]
    keep = keep[np.isfinite(r[keep])]
    if len(keep) == 0:
        return np.eye(4), np.inf
    T, r = _align(held_d, tree, T[keep], _schedule(cfg, cfg.iterations - _SCREEN_STEPS, _SCREEN_STEPS),
                  src_tree=cKDTree(held_d), back=back, weights=weights, min_points=cfg.min_points)
    best = int(np.argmin(r))
    return T[best], float(r[best])


def align_local(T: np.ndarray, src: np.ndarray, tree: cKDTree, cfg: ArrangementConfig, *,
                back: np.ndarray | None = None) -> np.ndarray:
    """``T [S, 4, 4]`` carried on by ``cfg.local_steps`` fine ICP steps of a local part ``src``
    alone onto the points of ``tree`` (with ``back``, the target points near the moved part must be
    matched too: symmetric). A start left with too few pairs, or a part with fewer than
    ``min_points`` points, keeps its ``T``."""
    if cfg.local_steps == 0 or len(src) < cfg.min_points:
        return T
    src_tree = cKDTree(src) if back is not None else None
    T2, r = _align(src, tree, T, [cfg.trim] * cfg.local_steps, src_tree=src_tree, back=back, min_points=cfg.min_points)
    return np.where(np.isfinite(r)[:, None, None], T2, T)


def register_local(T: np.ndarray, held_d: np.ndarray, part: np.ndarray, held_now: np.ndarray, tree: cKDTree,
                   cfg: ArrangementConfig) -> np.ndarray:
    """A registration ``T`` [4, 4] of a demonstration's held points ``held_d`` onto ``held_now``
    (tree ``tree``) finished on the part ``part`` [M_d] bool that meets the fixture, matched both
    ways with the current points within ``trim`` of it (:func:`align_local`)."""
    src = held_d[part]
    if cfg.local_steps == 0 or len(src) < cfg.min_points:
        return T
    near = cKDTree(src @ T[:3, :3].T + T[:3, 3]).query(held_now, distance_upper_bound=cfg.trim)[0]
    return align_local(T[None], src, tree, cfg, back=held_now[np.isfinite(near)])[0]


def match_far_end(T: np.ndarray, held_d: np.ndarray, held_now: np.ndarray, u_d: np.ndarray) -> np.ndarray:
    """The registration ``T`` [4, 4] (G_d to G) slid along ``u_d`` (a unit direction in G_d, turned
    by ``T``) so that the demonstration's held points ``held_d`` reach as far along it as the current
    ones ``held_now`` (:data:`FAR_END_QUANTILE` of each)."""
    u = T[:3, :3] @ u_d
    end_d = np.quantile((held_d @ T[:3, :3].T + T[:3, 3]) @ u, FAR_END_QUANTILE)
    out = np.array(T, dtype=np.float64)
    out[:3, 3] += (np.quantile(held_now @ u, FAR_END_QUANTILE) - end_d) * u
    return out


def cylinder_axis(xyz: np.ndarray, u: np.ndarray) -> np.ndarray | None:
    """The axis direction of a round object's points ``xyz [N, 3]``, fitted as a cylinder (robust
    least squares on the distances to its axis) on the part :data:`AXIS_PART` of its length
    furthest along ``u`` (a unit guess of the axis, a few degrees off at most, which it is started
    from and points the same way as); None where fewer than 30 points make that part or they lie
    further than :data:`AXIS_RMS` from the cylinder (the object is not round).

    A held object seen from one side is a partial cylinder: on the held-out bottles this fit put
    the axis within 1.0 degree of the truth (median 0.3), where registering the demonstrated
    bottles of other sizes onto it tilted them a median 1.9 and up to 15 degrees off it.
    """
    u = np.asarray(u, dtype=np.float64) / np.linalg.norm(u)
    t = xyz @ u
    lo, hi = np.quantile(t, [1.0 - FAR_END_QUANTILE, FAR_END_QUANTILE])
    part = xyz[t >= hi - AXIS_PART * (hi - lo)]
    if len(part) < 30:
        return None
    a, c, r, ok = fit_cylinder(part, u)
    if not ok or np.sqrt(np.mean((np.linalg.norm(radial(part, a, c), axis=1) - r) ** 2)) > AXIS_RMS:
        return None
    return a


def align_axis(T: np.ndarray, held_d: np.ndarray, a_d: np.ndarray, a_now: np.ndarray) -> np.ndarray:
    """The registration ``T`` [4, 4] (G_d to G) turned, about its moved held points' centroid, by the
    least rotation that takes the demonstration's axis ``a_d`` (in G_d) onto the current ``a_now``
    (in G): the turn about the axis and the offset stay the registration's."""
    a = T[:3, :3] @ a_d
    if np.linalg.norm(np.cross(a, a_now)) < 1e-12:
        return T
    return rotated_about_point(T, rotation_onto(a, a_now), (held_d @ T[:3, :3].T + T[:3, 3]).mean(axis=0))


def slide_end_on(A: np.ndarray, fixture: np.ndarray, u_d: np.ndarray, tree: cKDTree,
                 cfg: ArrangementConfig) -> np.ndarray:
    """Arrangements ``A [S, 4, 4]`` (G_d to W) of an end-on demonstration, each slid along its way
    ``u_d`` (a unit direction in G_d: the object's axis towards the part that meets the fixture) to
    the slide of the :attr:`~ArrangementConfig.end_slide_step` grid within
    :attr:`~ArrangementConfig.end_slide` that fits its ``fixture`` points best (the mean squared
    distance to the scene ``tree``, each capped at ``coarse_trim``; the nearer slide on a tie).

    A release of a held object met end-on is least pinned along that way: on raised trays the
    sampled releases stood the bottle 2-7 cm low, through the plate, beyond the coarse alignment's
    reach. Only the slides are searched, on every :data:`_SLIDE_STRIDE`-th fixture point; the
    alignments go on from the best one.
    """
    if cfg.end_slide <= 0 or len(A) == 0:
        return A
    n = int(np.floor(cfg.end_slide / cfg.end_slide_step + 1e-9))
    steps = np.arange(-n, n + 1) * cfg.end_slide_step
    steps = steps[np.argsort(np.abs(steps), kind="stable")]  # 0 first: ties keep the nearer slide
    u = A[:, :3, :3] @ u_d  # [S, 3] in W
    P = _apply(A, fixture[::_SLIDE_STRIDE])  # [S, N, 3]
    moved = P[:, None] + steps[None, :, None, None] * u[:, None, None, :]  # [S, L, N, 3]
    d, _ = tree.query(moved.reshape(-1, 3), distance_upper_bound=cfg.coarse_trim)
    cost = np.mean(np.minimum(d, cfg.coarse_trim).reshape(len(A), len(steps), -1) ** 2, axis=2)
    out = np.array(A, dtype=np.float64)
    out[:, :3, 3] += steps[np.argmin(cost, axis=1)][:, None] * u
    return out


def refine_releases(X_WG: np.ndarray, scene_xyz_W: np.ndarray, grasp_xyz_G: np.ndarray,
                    arrangements: DemoArrangements) -> Refined:
    """Refine each release candidate ``X_WG [K, 4, 4]`` on the arrangement it fits best (see the
    module docstring); :class:`~manip_system.learning.refine.Refined`'s ``patch`` is the index of
    that demonstration.

    Args:
        X_WG: candidate release poses of G in W.
        scene_xyz_W: ``[N, 3]`` scene cloud in W [m].
        grasp_xyz_G: ``[M, 3]`` grasp cloud in G [m] (the fingers and the held object).
        arrangements: the demonstrations' arrangements.
    """
    cfg = arrangements.config
    X0 = np.array(X_WG, dtype=np.float64).reshape(-1, 4, 4)
    X = X0.copy()
    K = len(X)
    residual = np.full(K, 2 * cfg.trim ** 2)
    best_demo = np.full(K, -1, dtype=np.int64)
    shift, turn = np.zeros(K), np.zeros(K)
    scene = np.asarray(scene_xyz_W, dtype=np.float64).reshape(-1, 3)
    held_now = held_points(grasp_xyz_G, cfg)
    if K == 0 or len(scene) < cfg.min_points or len(held_now) < cfg.min_points:
        return Refined(X, residual, best_demo, shift, turn)
    held_tree = cKDTree(held_now)

    def register(d: int) -> tuple[np.ndarray, float]:
        held_d, u, a_d = arrangements.held_points(d), arrangements.far_ends[d], arrangements.axes[d]
        T, r = register_held(held_d, held_now, cfg, arrangements.contact_weights[d], tree=held_tree)
        if not np.isfinite(r):
            return T, r
        if u is None:  # finished on the local part, then turned onto the current round body
            T = register_local(T, held_d, arrangements.local_parts[d][0], held_now, held_tree, cfg)
            body_d = arrangements.bodies[d]
            return (T if body_d is None or body_now is None else turned_onto(T, body_d, body_now)), r
        # end-on: a round object's axes aligned (the registration tilts one of another size), then
        # the far ends matched
        a_now = None if a_d is None else cylinder_axis(held_now, T[:3, :3] @ a_d)
        if a_now is not None:
            T = align_axis(T, held_d, a_d, a_now)
        return match_far_end(T, held_d, held_now, u), r

    _ = arrangements.axes, arrangements.far_ends, arrangements.bodies, arrangements.peg_clearance  # cached before the threads share them
    body_now = round_body(held_now) if any(b is not None for b in arrangements.bodies) else None
    regs = _map(register, range(len(arrangements)))
    demos = [d for d, (_, r) in enumerate(regs) if np.isfinite(r)]
    if not demos:
        return Refined(X, residual, best_demo, shift, turn)
    tree = cKDTree(scene)

    def place(d: int) -> np.ndarray:  # demonstration d's arrangement where each candidate puts it
        A, u = X @ regs[d][0], arrangements.far_ends[d]
        return A if u is None else slide_end_on(A, arrangements.fixture_points(d), u, tree, cfg)

    # A few steps for every (candidate, demonstration), then each candidate's best few to the end.
    fits = dict(zip(demos, _map(lambda d: _align(arrangements.fixture_points(d), tree, place(d),
                                                 _schedule(cfg, _SCREEN_STEPS), min_points=cfg.min_points), demos)))
    total = np.stack([fits[d][1] + regs[d][1] for d in demos], axis=1)  # [K, D']
    keep = np.argsort(total, axis=1, kind="stable")[:, :cfg.keep]
    kept = [np.flatnonzero((keep == j).any(axis=1) & np.isfinite(total[:, j])) for j in range(len(demos))]

    def finish(j: int) -> tuple[np.ndarray, np.ndarray] | None:
        if len(kept[j]) == 0:
            return None
        fixture = arrangements.fixture_points(demos[j])
        A, r = _align(fixture, tree, fits[demos[j]][0][kept[j]], _schedule(cfg, cfg.iterations - _SCREEN_STEPS, _SCREEN_STEPS),
                      min_points=cfg.min_points)
        return align_local(A, fixture[arrangements.local_parts[demos[j]][1]], tree, cfg), r

    trusted: list[list[tuple[float, np.ndarray, int]]] = [[] for _ in range(K)]
    for j, (d, done) in enumerate(zip(demos, _map(finish, range(len(demos))))):
        if done is None:
            continue
        ks, (A, r) = kept[j], done
        X_new = A @ np.linalg.inv(regs[d][0])
        for i, k in enumerate(ks):
            dp, da = pose_distance(X0[k], X_new[i])
            if np.isfinite(r[i]) and dp <= cfg.max_shift and da <= cfg.max_turn:
                trusted[k].append((float(r[i] + regs[d][1]), X_new[i], d))
    for k, fits_k in enumerate(trusted):
        if not fits_k:
            continue
        score, X_best, d = min(fits_k, key=lambda f: f[0])
        X[k] = consensus_pose(X_best, [f[1] for f in fits_k], cfg.agree_shift, cfg.agree_turn)
        residual[k], best_demo[k] = score, d
    # candidates refined onto the same release are further estimates of it: each is averaged with
    # the others that agree with it
    refined = np.flatnonzero(best_demo >= 0)
    alone = X.copy()
    for k in refined:
        X[k] = consensus_pose(alone[k], [alone[j] for j in refined if j != k], cfg.agree_shift, cfg.agree_turn)
    # a round body hung on a peg: threaded on the scene's peg, as far from its root as demonstrated
    clearance = arrangements.peg_clearance
    for k in refined:
        d = int(best_demo[k])
        if body_now is not None and clearance is not None and arrangements.pegs[d] is not None:
            X[k] = threaded(X[k], regs[d][0], arrangements.pegs[d], body_now, scene, clearance)
        shift[k], turn[k] = pose_distance(X0[k], X[k])
    return Refined(X, residual, best_demo, shift, turn)


def _map(fn, items) -> list:
    """``[fn(x) for x in items]``, spread over ``torch.get_num_threads()`` threads: the work is the
    KD-tree queries and array products of independent alignments, which release the GIL, so two
    cores take about 0.6 of one's time. The results are the same either way."""
    items = list(items)
    n = min(torch.get_num_threads(), len(items))
    if n <= 1:
        return [fn(x) for x in items]
    with ThreadPoolExecutor(max_workers=n) as pool:
        return list(pool.map(fn, items))


