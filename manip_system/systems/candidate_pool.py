"""The candidates a supervisor plans, from the pool a proposer returned (no simulator).

Before any planning, the :class:`~manip_system.systems.supervisor.Supervisor` turns the proposer's
pool (``SupervisorConfig.proposal_pool`` candidates when it knows the floor) into the
``num_candidates`` it plans, skipping candidates whose grasp cloud would reach below the floor:

- pick candidates are centred on the pads and backed off the part under their fingertips by the
  planner's geometry, those left off the pads' middle planned last (:func:`pick_candidates`);
- place candidates are seated on the support under the held object where ``place_seat`` is set
  (:mod:`.release_seat`), and the releases from above (``place_down_cone_deg``) and those seated
  on a support are taken first and searched first (:func:`place_candidates`,
  :func:`search_order`); a mug release is threaded on the peg its handle meets as the search
  reaches it (:func:`threaded_releases` does it for all at once).

The same steps serve ``bench propose --as-stack``, which scores the candidate the stack would try
first beside the model's own best.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from manip_system.core.floor import floor_clear
from manip_system.core.types import PoseProposals
from manip_system.systems.held_body import BODY_MARGIN, fit_body, fit_hole, thread_on_peg
from manip_system.systems.release_seat import beyond_fingers, held_axis, seat, turned_over
from manip_system.systems.release_turns import peg_axis, refine_axis

if TYPE_CHECKING:  # the supervisor imports this module
    from manip_system.planning.planner import Planner
    from manip_system.systems.supervisor_config import SupervisorConfig


def above_floor(proposals: PoseProposals, grasp_xyz_G: np.ndarray, config: SupervisorConfig,
                floor_z: float | None, prefer: np.ndarray | None = None,
                marks: dict[str, np.ndarray] | None = None) -> tuple[PoseProposals, int]:
    """The first ``config.num_candidates`` of ``proposals`` at which the grasp cloud stays above the
    floor (:func:`floor_clear` with ``config.floor_margin``), order kept, and the number of candidates
    skipped before the last of them for going below it. With ``prefer`` (``[K]`` bool), the
    preferred ones are taken first and the rest fill up. Each of ``marks`` (name: ``[K]`` bool) is
    kept in ``info[name]`` for the candidates taken (:func:`search_order` reads them)."""
    K = config.num_candidates
    n = len(proposals)
    clear = floor_clear(np.asarray(proposals.X_WG), grasp_xyz_G, floor_z, config.floor_margin)
    if prefer is None:
        kept = np.flatnonzero(clear)[:K]
    else:
        kept = np.sort(np.concatenate([np.flatnonzero(clear & prefer), np.flatnonzero(clear & ~prefer)])[:K])
    below = int(np.count_nonzero(~clear[: kept[-1] + 1])) if len(kept) else n
    out = proposals.take(kept)
    if marks:
        out = PoseProposals(out.X_WG, out.scores, out.stage,
                            {**out.info, **{name: np.asarray(m)[kept].tolist() for name, m in marks.items()}})
    return out, below


def from_above(proposals: PoseProposals, cone_deg: float | None) -> np.ndarray | None:
    """``[K]`` bool: candidates whose z_G lies within ``cone_deg`` of straight down (None when the
    cone is off)."""
    if cone_deg is None:
        return None
    return -np.asarray(proposals.X_WG)[:, 2, 2] >= np.cos(np.radians(cone_deg)) - 1e-12


def seated(proposals: PoseProposals, grasp_xyz_G: np.ndarray, scene_xyz_W: np.ndarray, config: SupervisorConfig,
           floor_z: float | None) -> PoseProposals:
    """``proposals`` with each candidate seated on the support under the held object
    (:func:`.release_seat.seat`, ``config.place_seat_clearance`` above it; the held object is the
    grasp cloud beyond the finger pads) and its approach hint turned with it. A candidate whose grasp
    cloud reaches below the floor is first turned over about the held object's base
    (:func:`.release_seat.turned_over`: the mirror image of a release under a thin tray) and kept so
    only if it then seats. ``info["seat"]`` gets, per candidate, ``[lift mm, tilt deg, turned over]``
    or None where it is kept as proposed. Exact approaches (a scripted proposer's) are left alone."""
    if "approach_W" in proposals.info:
        return proposals
    points = beyond_fingers(grasp_xyz_G)
    if len(points) < 10:  # too little of the held object to find its axis: all as proposed
        return PoseProposals(proposals.X_WG, proposals.scores, proposals.stage,
                             {**proposals.info, "seat": [None] * len(proposals)})
    held = held_axis(points)  # one held object for every candidate
    X = np.array(proposals.X_WG, dtype=float)
    hint = proposals.info.get("approach_hint_W")
    hint = None if hint is None else np.array(np.broadcast_to(np.asarray(hint, dtype=float).reshape(-1, 3),
                                                              (len(X), 3)))
    below = ~floor_clear(X, grasp_xyz_G, floor_z, config.floor_margin)
    seats = []
    for k in range(len(X)):
        start = turned_over(X[k], held) if below[k] else X[k]
        st = seat(start, held, scene_xyz_W, clearance=config.place_seat_clearance)
        if st is None:
            seats.append(None)
            continue
        if hint is not None:
            hint[k] = st.X_WG[:3, :3] @ X[k, :3, :3].T @ hint[k]
        X[k] = st.X_WG
        seats.append([round(1e3 * st.lift, 1), round(float(np.degrees(st.tilt)), 1), bool(below[k])])
    info = {**proposals.info, "seat": seats}
    if hint is not None:
        info["approach_hint_W"] = hint
    return PoseProposals(X, proposals.scores, proposals.stage, info)


@dataclass(frozen=True)
class PickCandidates:
    """Pick candidates ready to plan (:func:`pick_candidates`): ``proposals`` centred and backed
    off, the ``shifts`` along y_G and ``backs`` along -z_G that made them [m], and with
    ``pick_off_center`` set, which are still ``late`` (off the pads' middle by more) and the planning
    ``order`` that puts them last (both None otherwise: rank order)."""

    proposals: PoseProposals
    shifts: np.ndarray
    backs: np.ndarray
    late: np.ndarray | None = None
    order: np.ndarray | None = None

    def in_order(self) -> np.ndarray:
        """``[K, 4, 4]`` the candidates' poses in the order they are planned."""
        X = np.asarray(self.proposals.X_WG)
        return X if self.order is None else X[self.order]


def pick_candidates(proposals: PoseProposals, scene_xyz_W: np.ndarray, planner: Planner, opening: float,
                    config: SupervisorConfig) -> PickCandidates:
    """``proposals`` centred along the pads on the scene points between them
    (``Planner.center_grasps``) and backed off where the fingertips would close on a wider part
    (``Planner.back_off_grasps``), with those left more than ``config.pick_off_center`` off the
    pads' middle planned last."""
    X_centered, shifts = planner.center_grasps(proposals.X_WG, scene_xyz_W, opening)
    X_backed, backs = planner.back_off_grasps(X_centered, scene_xyz_W, opening)
    proposals = dataclasses.replace(proposals, X_WG=X_backed)
    if config.pick_off_center is None:
        return PickCandidates(proposals, shifts, backs)
    late = np.abs(planner.centering_residuals(proposals.X_WG, scene_xyz_W, opening)) > config.pick_off_center
    return PickCandidates(proposals, shifts, backs, late, np.argsort(late, kind="stable"))


def place_candidates(pool: PoseProposals, grasp_xyz_G: np.ndarray, scene_xyz_W: np.ndarray,
                     config: SupervisorConfig, floor_z: float | None) -> tuple[PoseProposals, int]:
    """The place candidates planned from ``pool``, and the number skipped for going below the floor:
    the first ``num_candidates`` above the floor, taking first the releases from above
    (``config.place_down_cone_deg``, marked ``info["from_above"]``) and, with ``config.place_seat``
    and ``place_seated_first``, the releases seated on a support (marked ``info["seated"]``; a
    release with no support under it is planned as proposed, after the seated ones)."""
    marks = {}
    cone = from_above(pool, config.place_down_cone_deg)
    if cone is not None:
        marks["from_above"] = cone
    if config.place_seat:
        pool = seated(pool, grasp_xyz_G, scene_xyz_W, config, floor_z)
        if config.place_seated_first and "seat" in pool.info:
            marks["seated"] = np.array([st is not None for st in pool.info["seat"]], dtype=bool)
    prefer = np.logical_and.reduce(list(marks.values())) if marks else None
    return above_floor(pool, grasp_xyz_G, config, floor_z, prefer=prefer, marks=marks)


#: The marks :func:`search_order` reads, first the strongest.
_SEARCH_MARKS = ("from_above", "seated")


def search_order(proposals: PoseProposals) -> list[int]:
    """Indices of ``proposals`` in the order a place search tries them: those marked
    ``info["from_above"]`` first, then those marked ``info["seated"]``, each group in rank order."""
    marks = [proposals.info[m] for m in _SEARCH_MARKS if m in proposals.info]
    return sorted(range(len(proposals)), key=lambda j: tuple(not m[j] for m in marks))


def threaded_releases(proposals: PoseProposals, grasp_xyz_G: np.ndarray, scene_xyz_W: np.ndarray,
                      held_xyz_G: np.ndarray | None = None) -> PoseProposals:
    """``proposals`` with each release threaded on the peg its held object meets, the handle's hole
    fitted to the grasp cloud (:func:`.held_body.thread_on_peg`, as the supervisor's place search
    does with ``place_thread_hole`` before planning each one); ``info["threaded"]`` marks them.
    ``held_xyz_G``: the held object's points in G that find the peg (the supervisor's come from the
    pick; default: the grasp cloud beyond the finger pads)."""
    grasp = np.asarray(grasp_xyz_G, dtype=np.float64).reshape(-1, 3)
    body = fit_body(beyond_fingers(grasp, margin=BODY_MARGIN))
    hole = fit_hole(grasp, body) if body is not None else None
    X = np.array(proposals.X_WG, dtype=float)
    done = [False] * len(X)
    if hole is not None:
        held = beyond_fingers(grasp) if held_xyz_G is None else np.asarray(held_xyz_G, dtype=np.float64)
        for k in range(len(X)):
            axis = peg_axis(X[k], held, scene_xyz_W) if len(held) else None
            axis = None if axis is None else refine_axis(axis, scene_xyz_W)
            thr = thread_on_peg(X[k], hole, axis, scene_xyz_W)
            if thr is not None:
                X[k], done[k] = thr.X_WG, True
    return PoseProposals(X, proposals.scores, proposals.stage, {**proposals.info, "threaded": done})
