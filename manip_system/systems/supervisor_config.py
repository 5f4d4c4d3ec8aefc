"""The supervisor's settings (:class:`SupervisorConfig`), apart from the state machine that reads them
(:mod:`manip_system.systems.supervisor`) so that the modules it uses can name them too."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SupervisorConfig:
    """Settings of the supervisor.

    Attributes:
        period: update period [s] (proposals and planning run in this update).
        settle_time: wait before the first observation [s].
        num_candidates: K, candidates planned per stage (the proposer's best).
        proposal_pool: candidates asked of the proposer per stage when the supervisor has a floor
            (``Supervisor(floor_z=...)``); the first ``num_candidates`` above it are planned. The
            ranking is a prefix order, so with none below the floor these are the proposer's top K.
        floor_margin: a candidate whose grasp cloud reaches more than this below the floor is
            skipped [m].
        max_grasp_attempts: pick attempts, each with a new observation and proposals (a new seed): a
            grasp that closed on nothing uses one, and so does a pick search in which no candidate had a
            plan; the last ends with GRASP_FAILED / NO_FEASIBLE_PICK. With 3, a third grasp picked 4 of
            10 bottles whose first two closed on nothing, and searching again after a search without a
            plan rescued 2 of 14 episodes that had ended NO_FEASIBLE_PICK.
        pick_off_center: pick candidates that still lie more than this [m] along y_G from the middle
            of the points between their pads once centred (``Planner.centering_residuals``: the
            centering's bound was reached) are planned after the others; None (the default) plans
            them in rank order. Of 900 bottle pick candidates (the top 10 of 90 all-combined and
            unseen-instance scenes), 74 lay 5 mm or more off once centred, 3 of them within 6 mm
            (12 mm across the pads) and 15 degrees of a cap grasp by ground truth, against 409 of
            the 813 under 3 mm.
        min_scene_points: fewer scene points than this is EMPTY_CLOUD.
        min_grasp_points: fewer grasp-cloud points than this is EMPTY_CLOUD.
        closed_width: a measured finger separation below this [m] means the fingers closed on nothing.
        open_margin: a separation above the approach opening minus this [m] means they did not close.
        inspect: move the held object to the inspection pose before observing it.
        inspect_settle: wait at the inspection pose before observing [s].
        num_approaches: place approach directions tried per candidate (from :mod:`.approach`).
        max_regrasps: times the object is put back and picked again when no place candidate has a plan.
        regrasp_distance, regrasp_angle: after a put-back, pick candidates within both this distance [m]
            and this angle [rad] of an earlier grasp are skipped.
        put_back_height: the put-back releases the object this much above where it was grasped [m].
        place_turns_deg: turns [degrees] about the peg a release hangs on (:mod:`.release_turns`)
            tried, in order, when a place candidate fails at the place pose itself; () disables.
        place_slides_m: slides [m] along the peg a release hangs on (its direction from the clouds),
            tried, in order, after the turns, for the same candidates; () (the default) disables. A
            mug threaded on the peg hangs wherever along it: mug default seed 516 (at 5e7a5b6 no
            place plan in either grasp, the fingers 2-19 mm into the hanger at every release) was
            placed with its first candidate slid 2 cm.
        place_turn_candidates: only the first this many place candidates are turned (a low-ranked
            release, turned, spent a minute planning and still missed the peg).
        place_last_turns_deg: turns [degrees] tried, as :attr:`place_turns_deg` are, for the same
            candidates, once every candidate has been searched without a plan on a peg; () (the
            default) disables. A turn this large swings the mug far when let go, so it comes last.
        place_along_peg: approach a release at which the held object meets a peg along the peg,
            towards its root, first (a turned release always is). On the unseen-instance and
            all-combined mug splits at c86c1af, 24 of the 26 releases that missed the peg had been
            approached more than 35 degrees off the peg's true axis (median 75), the placed ones a
            median 19-24 degrees off.
        place_peg_cone_deg: at a release where the held object meets a peg, approaches more than
            this many degrees off the peg's direction are not tried until no candidate has a plan
            with one inside it (the candidate is set aside, as for ``place_max_inside``); None (the
            default) tries them in turn. A handle slides onto a peg only along it: over the 250
            learned mug episodes at c3bc1a7, 199 of the 205 threaded releases approached within 10
            degrees of the true peg axis placed the mug, 2 of the 9 approached 60 or more off it.
        place_peg_preplace: at a release where the held object meets a peg, an approach along the
            peg whose pre-place pose collides is planned again with the pre-place this far [m] back
            along it (past the peg's tip); None (the default) does not. Of those 9 mug releases, 4
            had been approached off the peg because the held mug, 10 cm back along the peg, still
            touched its tip.
        place_need_peg: a release at which the held object meets no peg (none found in the scene
            cloud by its hole or along it) is planned only after every other candidate has been
            searched, and, while a regrasp is left (``max_regrasps``), not executed: the object is
            put back and picked again, as when no candidate has a plan. False (the default) plans
            candidates in order whatever they meet. A mug let go with no peg through its handle
            mostly falls: of the 10 such releases of the 250 learned mug episodes at e278d0e, 2
            hung.
        place_max_inside: a place candidate (with the approach chosen for it) is set aside when more
            than this many points of the inspected grasp cloud lie inside a fixture at some pose of
            the final placing motion (:meth:`Planner.held_inside_fixtures`); the candidates set
            aside are planned, in order, only when no other has a plan. None (the default) skips the
            test: a bottle's release rests on the tray floor, while a mug threaded on its peg
            touches nothing (``default_supervisor_config`` sets it for the mug).
        place_min_body_radii: a place candidate at which the peg's axis (from the clouds, as for
            the turns) passes fewer than this many body radii from the held object's own axis (a
            cylinder fitted to the inspected grasp cloud, :mod:`.held_body`) would run the peg
            through the body, not the handle: it is set aside, and planned, in order, only when no
            other has a plan. None (the default) skips the test; ``default_supervisor_config`` sets
            it for the mug.
        place_thread_hole: move each place candidate at which the held object meets a peg (found
            as for the turns, else the line of scene points beside the hole,
            :func:`.release_turns.line_near`, within 45 degrees of the hole's axis) so that the
            held mug's handle hole, fitted to the inspected grasp cloud
            (:func:`.held_body.fit_hole`), lies on the peg's axis, its axis along the peg
            (:func:`.held_body.threaded`), then slide it, and each of its turns, up the peg until
            the body, swinging down to hang, clears the post (:func:`.held_body.hang_slide`), before
            planning it; off by default, ``default_supervisor_config`` sets it for the mug. On mug
            unseen instances it placed 38/50 against 29/50, on all combined 37/50 against 22/50.
        place_seat: seat each place candidate on the support under the held object
            (:mod:`.release_seat`: its axis along the support's normal, its base ``place_seat_clearance``
            above it) before planning; one with no support found is planned as proposed. Off by
            default, set for the bottle by ``default_supervisor_config``: at the releases of learned
            bottle episodes the base lay 2-4 cm under the tray's plate as proposed.
        place_seated_first: with ``place_seat``, the seated releases are kept and planned before
            those with no support found under them (which are planned as proposed). On 20 held-out
            bottle all-combined scenes, the release tried first was unseated in 4, 26-102 degrees
            off a valid one, and in 2 of them a lower-ranked release seated within 0.5 cm and 1.2
            degrees of one (``bench propose --as-stack``).
        place_seat_clearance: the base's height above the support at a seated release [m].
        place_propose_floor: ask the place proposer with the floor (``Supervisor(floor_z=...)``),
            so that its samples through the table are turned over while they are sampled and rank
            last (:mod:`manip_system.core.floor`). Off: with it on for the bottle (at 81039d4),
            all combined 608, whose 30 releases had all gone below the floor, placed, but over
            four splits 5 episodes were lost and 3 gained (docs/measured.md), the stack's own
            floor test and seating already turning such releases over.
        place_down_cone_deg: place candidates whose approach axis z_G lies more than this many
            degrees from straight down are planned after the others, and only the first
            ``num_candidates`` above the floor in that order are kept; None (the default) keeps the
            proposer's order. The place model is equivariant and so blind to gravity: for the mug it
            also proposes the release threaded on the peg upside down, the gripper under the mug,
            which every one of the 10 demonstrations released from above (z_G within 25 degrees of
            straight down). ``default_supervisor_config`` sets it for the mug.
        place_energy_ratio: place candidates whose template energy (``info["template_energy"]``, how
            unlike every demonstration the scene looks from them) exceeds this many times the lowest
            of the call are not tried; None tries every candidate.
        motion_slack: a motion not finished this long [s] after its planned duration is a TIMEOUT.
        timeout: simulated-time limit of the whole episode [s].
        seed: base seed of the proposals (attempt and stage are added).
    """

    period: float = 0.05
    settle_time: float = 0.3
    num_candidates: int = 10
    proposal_pool: int = 30
    floor_margin: float = 0.01
    max_grasp_attempts: int = 3
    pick_off_center: float | None = None
    min_scene_points: int = 50
    min_grasp_points: int = 20
    closed_width: float = 0.003
    open_margin: float = 0.004
    inspect: bool = True
    inspect_settle: float = 0.3
    num_approaches: int = 2
    max_regrasps: int = 1
    regrasp_distance: float = 0.02
    regrasp_angle: float = 0.5
    put_back_height: float = 0.01
    place_turns_deg: tuple[float, ...] = (15.0, -15.0, 30.0, -30.0, 45.0, -45.0)
    place_slides_m: tuple[float, ...] = ()
    place_turn_candidates: int = 3
    place_last_turns_deg: tuple[float, ...] = ()
    place_along_peg: bool = True
    place_peg_cone_deg: float | None = None
    place_peg_preplace: float | None = None
    place_need_peg: bool = False
    place_max_inside: int | None = None
    place_min_body_radii: float | None = None
    place_thread_hole: bool = False
    place_seat: bool = False
    place_seated_first: bool = True
    place_seat_clearance: float = 0.005
    place_propose_floor: bool = False
    place_down_cone_deg: float | None = None
    place_energy_ratio: float | None = 3.0
    motion_slack: float = 5.0
    timeout: float = 90.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("period", "closed_width", "open_margin", "motion_slack", "timeout"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SupervisorConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in ("settle_time", "inspect_settle", "min_scene_points", "min_grasp_points", "seed",
                     "max_regrasps", "regrasp_distance", "regrasp_angle", "put_back_height", "floor_margin",
                     "place_turn_candidates", "place_seat_clearance"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"SupervisorConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.place_min_body_radii is not None and not self.place_min_body_radii > 0:
            raise ValueError(f"SupervisorConfig.place_min_body_radii must be > 0 or None, got {self.place_min_body_radii}")
        if self.pick_off_center is not None and not self.pick_off_center > 0:
            raise ValueError(f"SupervisorConfig.pick_off_center must be > 0 or None, got {self.pick_off_center}")
        if self.place_peg_cone_deg is not None and not 0 < self.place_peg_cone_deg < 180:
            raise ValueError(f"SupervisorConfig.place_peg_cone_deg must be in (0, 180) degrees or None, "
                             f"got {self.place_peg_cone_deg}")
        if self.place_peg_preplace is not None and not 0 < self.place_peg_preplace <= 0.5:
            raise ValueError(f"SupervisorConfig.place_peg_preplace must be in (0, 0.5] m or None, "
                             f"got {self.place_peg_preplace}")
        if self.place_max_inside is not None and not self.place_max_inside >= 0:
            raise ValueError(f"SupervisorConfig.place_max_inside must be >= 0 or None, got {self.place_max_inside}")
        if self.place_down_cone_deg is not None and not 0 < self.place_down_cone_deg <= 180:
            raise ValueError(f"SupervisorConfig.place_down_cone_deg must be in (0, 180] degrees or None, "
                             f"got {self.place_down_cone_deg}")
        if self.place_energy_ratio is not None and not self.place_energy_ratio >= 1:
            raise ValueError(f"SupervisorConfig.place_energy_ratio must be >= 1 or None, got {self.place_energy_ratio}")
        for name in ("num_candidates", "proposal_pool", "max_grasp_attempts", "num_approaches"):
            if not getattr(self, name) >= 1:
                raise ValueError(f"SupervisorConfig.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("place_turns_deg", "place_last_turns_deg"):
            turns = tuple(float(a) for a in getattr(self, name))
            if not all(np.isfinite(a) and 0 < abs(a) <= 180 for a in turns):
                raise ValueError(f"SupervisorConfig.{name} must hold non-zero angles in [-180, 180] degrees, "
                                 f"got {getattr(self, name)!r}")
            object.__setattr__(self, name, turns)
        slides = tuple(float(d) for d in self.place_slides_m)
        if not all(np.isfinite(d) and 0 < abs(d) <= 0.1 for d in slides):
            raise ValueError(f"SupervisorConfig.place_slides_m must hold non-zero slides in [-0.1, 0.1] m, "
                             f"got {self.place_slides_m!r}")
        object.__setattr__(self, "place_slides_m", slides)
