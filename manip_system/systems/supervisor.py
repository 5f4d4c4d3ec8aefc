"""The Supervisor system: the pick-and-place episode as a state machine, from measurements only.

Phases (:class:`Phase`)::

    SETTLE -> OBSERVE_PICK -> PROPOSE_PICK (propose, filter, plan) -> EXECUTE_PICK (approach, close, lift)
      -> INSPECT (show the held object to the cameras) -> OBSERVE_PLACE (O_e in G, scene without it)
      -> PROPOSE_PLACE (propose, choose approach, plan) -> EXECUTE_PLACE (place, open, retreat) -> DONE

Every path ends in DONE with a typed :class:`Outcome` and a reason. Planning failures move on to the
next candidate (``Planner.filter_candidates``); a grasp that closed on nothing, or a pick search in
which no candidate had a plan, is retried with a new observation and new proposals
(``max_grasp_attempts``); losing the object later ends with GRASP_LOST.
When no place candidate has a plan (the grasp taken may leave every release out of the arm's reach),
the object is put back where it was picked and picked again, away from that grasp (``max_regrasps``):
EXECUTE_PLACE then returns to OBSERVE_PICK instead of DONE. With ``place_need_peg``, so is it when
the only releases with a plan let the held object go meeting no peg.
Before planning, candidates whose grasp cloud would reach below the table (``floor_z``) are
skipped, from a pool larger than the K planned, and pick candidates are centered along the finger
pads on the observed points between them (``Planner.center_grasps``), then backed off where
their fingertips would close on a part wider than the rest between the pads
(``Planner.back_off_grasps``, off unless ``PlannerConfig.grasp_tip_backoff`` is set). A place candidate that fails
at the place pose itself is tried turned about the peg its held object would hang on
(:mod:`.release_turns`, ``place_turns_deg``), approached along the peg.
Grasps are judged from the measured WSG finger separation only. Proposals, planning and observations
run inside the periodic unrestricted update (``period``, default 20 Hz); the requests go out on the
``observation_request`` / ``proposal_request`` outputs and the answers are read one period later.
The plan for the :class:`~manip_system.planning.executor.PlanExecutor` goes out on ``plan``.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Any

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, LeafSystem, State

from manip_system.core.floor import check_floor
from manip_system.core.types import PointCloud, PoseProposals
from manip_system.planning.ik import RejectReason
from manip_system.planning.paths import check_path
from manip_system.planning.planner import Planner, place_pose_rejection
from manip_system.planning.plans import GripperAction, KeyPose, Plan, PlanSegment, Rejection
from manip_system.planning.timing import time_parameterize
from manip_system.sim.perception import GraspCrop
from manip_system.sim.tasks import inspection_pose
from manip_system.systems import candidate_pool
from manip_system.systems.approach import directions_around, rank_approaches
from manip_system.systems.held_body import (
    BODY_MARGIN,
    Body,
    Hole,
    fit_body,
    fit_hole,
    off_post,
    peg_through_body,
    thread_on_peg,
)
from manip_system.systems.observer import Observation, ObservationRequest
from manip_system.systems.proposer import ProposalRequest, ProposalResult
from manip_system.systems.release_seat import beyond_fingers
from manip_system.systems.release_turns import peg_axis, refine_axis, turned
from manip_system.systems.supervisor_config import SupervisorConfig

#: Keys of :attr:`SupervisorState.timings` (wall seconds).
TIMING_KEYS = ("perception", "proposal", "planning", "execution")


class Outcome(str, Enum):
    """How an episode ended (``RUNNING`` until it does)."""

    RUNNING = "running"
    SUCCESS = "success"  #: placed, released and retreated with no failure detected
    EMPTY_CLOUD = "empty_cloud"  #: too few points in a scene or grasp observation
    NO_FEASIBLE_PICK = "no_feasible_pick"  #: no proposal, or no pick candidate had a plan
    GRASP_FAILED = "grasp_failed"  #: every grasp attempt closed on nothing (or did not close)
    GRASP_LOST = "grasp_lost"  #: the object was lost after a detected grasp
    NO_FEASIBLE_PLACE = "no_feasible_place"  #: no proposal, or no place candidate had a plan
    TIMEOUT = "timeout"  #: the episode or a motion took too long (simulated time)
    ERROR = "error"  #: an unexpected exception (its message is the reason)


class Phase(str, Enum):
    SETTLE = "settle"
    OBSERVE_PICK = "observe_pick"
    PROPOSE_PICK = "propose_pick"
    EXECUTE_PICK = "execute_pick"
    INSPECT = "inspect"
    OBSERVE_PLACE = "observe_place"
    PROPOSE_PLACE = "propose_place"
    EXECUTE_PLACE = "execute_place"
    DONE = "done"


@dataclass(frozen=True)
class SupervisorState:
    """Everything the supervisor knows; immutable (each update makes a new one).

    Attributes:
        phase, outcome, reason: where it is and, once DONE, how it ended.
        t_phase: simulated time the phase began [s].
        attempt: grasp attempts begun (put-backs included).
        regrasps: put-backs begun; ``putting_back``: the plan being executed is one.
        grasps_tried: ``[4, 4]`` grasp poses whose place failed (avoided when picking again).
        observation_request, proposal_request: the pending requests.
        plan: the plan sent to the executor; ``plan_sent``: when [s].
        pick_plan: the executed pick plan (its held-object points are used for the place).
        scene, grasp: the latest scene cloud (W) and grasp cloud (G).
        proposals: the latest proposals.
        timings: wall seconds per :data:`TIMING_KEYS`.
        log: (simulated time, phase) of every transition.
        info: chosen candidate indices, rejections, approach, widths.
        wall_last: ``time.perf_counter()`` at the end of the last update.
    """

    phase: Phase = Phase.SETTLE
    outcome: Outcome = Outcome.RUNNING
    reason: str = ""
    t_phase: float = 0.0
    attempt: int = 0
    regrasps: int = 0
    putting_back: bool = False
    grasps_tried: tuple = ()
    observation_request: ObservationRequest | None = None
    proposal_request: ProposalRequest | None = None
    plan: Plan | None = None
    plan_sent: float = 0.0
    pick_plan: Plan | None = None
    scene: PointCloud | None = None
    grasp: PointCloud | None = None
    proposals: PoseProposals | None = None
    timings: dict = field(default_factory=lambda: {k: 0.0 for k in TIMING_KEYS})
    log: tuple = ((0.0, "settle"),)
    info: dict = field(default_factory=dict)
    wall_last: float | None = None

    def __deepcopy__(self, memo):  # immutable by convention: Drake copies abstract state every update
        return self

    @property
    def done(self) -> bool:
        return self.phase is Phase.DONE

    @property
    def pick_attempt(self) -> int:
        """Pick attempts begun, put-backs not counted (what ``max_grasp_attempts`` bounds)."""
        return self.attempt - self.regrasps


def _describe(rejections: tuple[Rejection, ...], n: int = 3) -> str:
    return "; ".join(r.describe() for r in rejections[:n]) + (f"; ... ({len(rejections)} in all)"
                                                             if len(rejections) > n else "")


#: ``Rejection.where`` of a (pose, approach) set aside by ``SupervisorConfig.place_max_inside``.
_SET_ASIDE = "placing_motion"
#: Approach directions closer than 10 degrees count as the same one.
_SAME_DIRECTION_COS = float(np.cos(np.radians(10.0)))


class _PlaceSearch:
    """Plans (release, approach) pairs for one place search, each at most once, and counts the
    grasp cloud's points inside the fixtures on the way in when a limit is given."""

    def __init__(self, planner: Planner, q_cmd: np.ndarray, held: np.ndarray, cloud, grasp_xyz_G: np.ndarray | None):
        self.planner, self.q_cmd, self.held, self.cloud, self.grasp = planner, q_cmd, held, cloud, grasp_xyz_G
        self._done: dict = {}
        self._inside: dict = {}  # points inside the fixtures, per (pose, approach)
        self.approaches: dict = {}  # ranked approach directions, per (pose, hint): see Supervisor._approaches

    def plan(self, X_WG: np.ndarray, approach_W: np.ndarray, limit: int | None,
             preplace_offset: float | None = None) -> tuple[Plan | Rejection, bool]:
        """(plan or rejection, whether it is new: not a repeat of an earlier call's); the pre-place
        pose ``preplace_offset`` [m] back along ``approach_W`` (default: the planner's)."""
        key = (np.round(X_WG, 9).tobytes(), np.round(approach_W, 9).tobytes(), preplace_offset)
        out = self._done.get(key)
        if out is not None and not (isinstance(out, Rejection) and out.where == _SET_ASIDE and limit is None):
            return out, False
        if key not in self._inside:
            self._inside[key] = (None if self.grasp is None or len(self.grasp) == 0
                                 else self.planner.held_inside_fixtures(X_WG, approach_W, self.grasp,
                                                                   preplace_offset=preplace_offset))
        inside = self._inside[key]
        if limit is not None and inside is not None and inside > limit:
            out = Rejection(RejectReason.COLLISION, _SET_ASIDE, f"{inside} points of the grasp cloud inside a "
                            f"fixture on the way in (more than {limit}); searched again last")
        else:
            out = self.planner.plan_place(X_WG, self.q_cmd, held_object_xyz_G=self.held, cloud=self.cloud,
                                          approach_W=approach_W, preplace_offset=preplace_offset)
            if isinstance(out, Plan):
                out.info["held_inside"] = inside
        self._done[key] = out
        return out, True


class Supervisor(LeafSystem):
    """Runs one pick-and-place episode (see the module docstring).

    Input ports:
        ``iiwa.position_measured`` [7], ``iiwa.position_commanded`` [7] (the executor's command; plans
        start there), ``wsg.state_measured`` [2], ``progress`` [2] (the executor's),
        ``observation`` (abstract :class:`~.observer.Observation`), ``proposals`` (abstract
        :class:`~.proposer.ProposalResult`).
    Output ports (all from state only):
        ``plan`` (abstract Plan or None), ``observation_request``, ``proposal_request``,
        ``status`` (abstract :class:`SupervisorState`).

    Args:
        planner: the planner (its collision model is of the station's plant).
        pick_grasp_cloud: O_e of the pick stage: the gripper's own points in G.
        opening: finger separation [m] of the pick approach.
        config: supervisor settings.
        meshcat: when given, clouds, candidates, the chosen poses and planned paths are drawn.
        floor_z: height in W of the support nothing can go through (the table top), or None. With
            it, ``proposal_pool`` candidates are asked for and the first ``num_candidates`` at which
            the grasp cloud stays above the floor are planned: an equivariant model cannot tell a
            release above a thin tray from its mirror image under it (the table itself lies below
            the perception crop), and on raised trays it ranked such releases first.
    """

    def __init__(
        self,
        planner: Planner,
        pick_grasp_cloud: PointCloud,
        *,
        opening: float,
        config: SupervisorConfig | None = None,
        meshcat: Any = None,
        floor_z: float | None = None,
    ) -> None:
        super().__init__()
        if pick_grasp_cloud.frame != "G" or len(pick_grasp_cloud) == 0:
            raise ValueError("pick_grasp_cloud must be a non-empty cloud in frame 'G'")
        if not 0.0 < opening <= 0.11:
            raise ValueError(f"opening must be in (0, 0.11] m, got {opening}")
        self.planner = planner
        self.pick_grasp_cloud = pick_grasp_cloud
        self.opening = float(opening)
        self.config = config or SupervisorConfig()
        self.meshcat = meshcat
        self.floor_z = check_floor(floor_z)
        self._q_meas = self.DeclareVectorInputPort("iiwa.position_measured", 7)
        self._q_cmd = self.DeclareVectorInputPort("iiwa.position_commanded", 7)
        self._wsg = self.DeclareVectorInputPort("wsg.state_measured", 2)
        self._progress = self.DeclareVectorInputPort("progress", 2)
        self._obs = self.DeclareAbstractInputPort("observation", AbstractValue.Make(Observation()))
        self._props = self.DeclareAbstractInputPort("proposals", AbstractValue.Make(ProposalResult()))
        self._state = self.DeclareAbstractState(AbstractValue.Make(SupervisorState()))
        ticket = {self.all_state_ticket()}
        for name, attr, default in (("plan", "plan", None), ("observation_request", "observation_request", None),
                                    ("proposal_request", "proposal_request", None)):
            self.DeclareAbstractOutputPort(name, lambda d=default: AbstractValue.Make(d),
                                           self._make_calc(attr), ticket)
        self.DeclareAbstractOutputPort("status", lambda: AbstractValue.Make(SupervisorState()),
                                       lambda c, o: o.set_value(self.status(c)), ticket)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.config.period, 0.0, self._update)

    @property
    def _num_asked(self) -> int:
        """Candidates asked of the proposer per stage."""
        cfg = self.config
        return cfg.num_candidates if self.floor_z is None else max(cfg.num_candidates, cfg.proposal_pool)

    def _make_calc(self, attr: str):
        def calc(context: Context, output) -> None:
            output.set_value(getattr(self.status(context), attr))
        return calc

    def status(self, context: Context) -> SupervisorState:
        """The current :class:`SupervisorState` (of this system's ``context``)."""
        return context.get_abstract_state(self._state).get_value()

    # -- the update ------------------------------------------------------------------------------
    def _update(self, context: Context, state: State) -> None:
        s = self.status(context)
        if s.done:
            return
        now = time.perf_counter()
        timings = dict(s.timings)
        if s.wall_last is not None:  # the simulation between updates
            timings["execution"] += now - s.wall_last
        s = replace(s, timings=timings)
        t = context.get_time()
        try:
            if t > self.config.timeout:
                new = self._finish(s, t, Outcome.TIMEOUT, f"episode exceeded {self.config.timeout:.0f} s "
                                   f"(simulated) in phase {s.phase.value}")
            else:
                new = self._step(context, s, t)
        except Exception as e:  # every path ends with an outcome, never a crash of the simulation
            new = self._finish(s, t, Outcome.ERROR, f"{type(e).__name__} in {s.phase.value}: {e}")
        state.get_mutable_abstract_state(self._state).set_value(replace(new, wall_last=time.perf_counter()))

    def _goto(self, s: SupervisorState, phase: Phase, t: float, **kw) -> SupervisorState:
        return replace(s, phase=phase, t_phase=t, log=s.log + ((round(t, 3), phase.value),), **kw)

    def _finish(self, s: SupervisorState, t: float, outcome: Outcome, reason: str) -> SupervisorState:
        return self._goto(s, Phase.DONE, t, outcome=outcome, reason=reason, observation_request=None,
                          proposal_request=None)

    def _pick_again(self, s: SupervisorState, t: float, **kw) -> SupervisorState:
        """Begin the next pick attempt: a new observation, then proposals with the next seed."""
        return self._goto(s, Phase.OBSERVE_PICK, t, attempt=s.attempt + 1, proposal_request=None,
                          observation_request=ObservationRequest(), **kw)

    def _add_time(self, s: SupervisorState, key: str, seconds: float) -> SupervisorState:
        return replace(s, timings={**s.timings, key: s.timings[key] + seconds})

    def _info(self, s: SupervisorState, **kw) -> SupervisorState:
        return replace(s, info={**s.info, **kw})

    def _width(self, context: Context) -> float:
        return float(self._wsg.Eval(context)[0])

    def _holding(self, width: float) -> bool:
        return self.config.closed_width < width < self.opening - self.config.open_margin

    def _motion(self, context: Context, s: SupervisorState, t: float) -> str:
        """"done", "running" or "stuck" for the plan sent to the executor."""
        progress = np.asarray(self._progress.Eval(context))
        if t - s.plan_sent >= 2 * self.config.period and progress[1] > 0.5:
            return "done"
        if s.plan is not None and t - s.plan_sent > s.plan.duration + self.config.motion_slack:
            return "stuck"
        return "running"

    def _step(self, context: Context, s: SupervisorState, t: float) -> SupervisorState:
        cfg = self.config
        P = Phase
        if s.phase is P.SETTLE:
            if t < cfg.settle_time:
                return s
            return self._goto(s, P.OBSERVE_PICK, t, observation_request=ObservationRequest(), attempt=1)

        if s.phase is P.OBSERVE_PICK:
            obs = self._observation(context, s)
            if obs is None:
                return s
            s = self._add_time(s, "perception", obs.seconds)
            self._draw_cloud("scene_cloud", obs.scene)
            if len(obs.scene) < cfg.min_scene_points:
                return self._finish(s, t, Outcome.EMPTY_CLOUD, f"scene cloud has {len(obs.scene)} points "
                                    f"(< {cfg.min_scene_points}) before the pick")
            req = ProposalRequest("pick", obs.scene, self.pick_grasp_cloud, cfg.seed + 1000 * s.attempt,
                                  self._num_asked)
            return self._goto(s, P.PROPOSE_PICK, t, scene=obs.scene, proposal_request=req)

        if s.phase is P.PROPOSE_PICK:
            res = self._proposals(context, s)
            if res is None:
                return s
            s = self._add_time(s, "proposal", res.seconds)
            if res.proposals is None or len(res.proposals) == 0:
                return self._finish(s, t, Outcome.NO_FEASIBLE_PICK,
                                    f"the pick proposer returned no candidates{': ' + res.error if res.error else ''}")
            away = self._away_from_tried(res.proposals, s.grasps_tried)
            if len(away) == 0:
                return self._finish(s, t, Outcome.NO_FEASIBLE_PLACE, f"every pick candidate of {len(res.proposals)} "
                                    "is near a grasp from which no place had a plan")
            proposals, below = self._above_floor(away, self.pick_grasp_cloud.xyz)
            s = self._info(s, pick_below_floor=s.info.get("pick_below_floor", []) + [below])
            if len(proposals) == 0:
                return self._finish(s, t, Outcome.NO_FEASIBLE_PICK, f"every pick candidate of {len(away)} puts "
                                    "the gripper below the floor")
            self._draw_poses("pick_candidates", proposals.X_WG)
            t0 = time.perf_counter()
            picks = candidate_pool.pick_candidates(proposals, s.scene.xyz, self.planner, self.opening, cfg)
            proposals, order = picks.proposals, picks.order
            s = self._info(s, pick_centering_mm=s.info.get("pick_centering_mm", []) + [
                [round(1000 * float(d), 1) for d in picks.shifts]], pick_backoff_mm=s.info.get("pick_backoff_mm", [])
                + [[round(1000 * float(d), 1) for d in picks.backs]])
            if picks.late is not None:
                s = self._info(s, pick_off_center=s.info.get("pick_off_center", []) + [
                    np.flatnonzero(picks.late).tolist()])
            q = np.asarray(self._q_cmd.Eval(context), dtype=float)
            out = self.planner.filter_candidates(proposals, q, stage="pick", cloud_xyz_W=s.scene.xyz,
                                                 opening=self.opening, order=order)
            s = self._add_time(s, "planning", time.perf_counter() - t0)
            rej = [r.describe() for r in out.rejections]
            s = self._info(s, pick_rejections=s.info.get("pick_rejections", []) + [rej])
            if not out.success:
                if s.pick_attempt < cfg.max_grasp_attempts:
                    return self._pick_again(s, t)
                return self._finish(s, t, Outcome.NO_FEASIBLE_PICK, f"no pick candidate of {len(proposals)} "
                                    f"had a plan in attempt {s.pick_attempt} of "
                                    f"{cfg.max_grasp_attempts}: {_describe(out.rejections)}")
            self._draw_plan("pick_plan", out.plan, out.plan.key_pose("grasp").X_WG)
            s = self._info(s, pick_index=out.index, pick_X_WG=out.plan.key_pose("grasp").X_WG.tolist())
            return self._goto(s, P.EXECUTE_PICK, t, proposals=proposals, plan=out.plan, plan_sent=t,
                              pick_plan=out.plan, proposal_request=None)

        if s.phase is P.EXECUTE_PICK:
            motion = self._motion(context, s, t)
            if motion == "running":
                return s
            if motion == "stuck":
                return self._finish(s, t, Outcome.TIMEOUT, "the pick motion did not finish")
            width = self._width(context)
            s = self._info(s, grasp_widths=s.info.get("grasp_widths", []) + [round(width, 5)])
            if not self._holding(width):
                what = "closed on nothing" if width <= cfg.closed_width else "did not close"
                if s.pick_attempt >= cfg.max_grasp_attempts:
                    return self._finish(s, t, Outcome.GRASP_FAILED, f"grasp {s.pick_attempt} of "
                                        f"{cfg.max_grasp_attempts}"
                                        f" {what} (finger separation {width * 1000:.1f} mm)")
                return self._pick_again(s, t)
            if not cfg.inspect:
                return self._goto(s, P.INSPECT, t, plan_sent=-np.inf)
            t0 = time.perf_counter()
            plan = self._inspection_plan(context)
            s = self._add_time(s, "planning", time.perf_counter() - t0)
            s = self._info(s, inspected=plan is not None)
            if plan is None:  # observe where it is
                return self._goto(s, P.INSPECT, t, plan_sent=-np.inf)
            return self._goto(s, P.INSPECT, t, plan=plan, plan_sent=t)

        if s.phase in (P.INSPECT, P.OBSERVE_PLACE, P.EXECUTE_PLACE):
            width = self._width(context)
            releasing = s.phase is P.EXECUTE_PLACE and float(self._progress.Eval(context)[0]) >= \
                s.plan.gripper[-1].time - 1e-6
            if not releasing and not self._holding(width):
                return self._finish(s, t, Outcome.GRASP_LOST, f"object lost in {s.phase.value}: finger "
                                    f"separation {width * 1000:.1f} mm")

        if s.phase is P.INSPECT:
            if np.isfinite(s.plan_sent):
                motion = self._motion(context, s, t)
                if motion == "stuck":
                    return self._finish(s, t, Outcome.TIMEOUT, "the inspection motion did not finish")
                if motion == "running":
                    return replace(s, t_phase=t)
            if t - s.t_phase < cfg.inspect_settle:
                return s
            q = np.asarray(self._q_meas.Eval(context), dtype=float)
            crop = GraspCrop(self.planner.model.X_WG(q))
            return self._goto(s, P.OBSERVE_PLACE, t, observation_request=ObservationRequest(crop))

        if s.phase is P.OBSERVE_PLACE:
            obs = self._observation(context, s)
            if obs is None:
                return s
            s = self._add_time(s, "perception", obs.seconds)
            self._draw_cloud("scene_cloud", obs.scene)
            if len(obs.scene) < cfg.min_scene_points or len(obs.grasp) < cfg.min_grasp_points:
                return self._finish(s, t, Outcome.EMPTY_CLOUD, f"place observation has {len(obs.scene)} scene "
                                    f"and {len(obs.grasp)} grasp points")
            req = ProposalRequest("place", obs.scene, obs.grasp, cfg.seed + 1000 * s.attempt + 1,
                                  self._num_asked, floor_z=self.floor_z if cfg.place_propose_floor else None)
            return self._goto(s, P.PROPOSE_PLACE, t, scene=obs.scene, grasp=obs.grasp, proposal_request=req)

        if s.phase is P.PROPOSE_PLACE:
            res = self._proposals(context, s)
            if res is None:
                return s
            s = self._add_time(s, "proposal", res.seconds)
            if res.proposals is None or len(res.proposals) == 0:
                return self._finish(s, t, Outcome.NO_FEASIBLE_PLACE,
                                    f"the place proposer returned no candidates{': ' + res.error if res.error else ''}")
            proposals, below = candidate_pool.place_candidates(res.proposals, s.grasp.xyz, s.scene.xyz, cfg,
                                                             self.floor_z)
            s = self._info(s, place_below_floor=s.info.get("place_below_floor", []) + [below])
            if "from_above" in proposals.info:
                s = self._info(s, place_from_above=s.info.get("place_from_above", []) + [
                    [bool(v) for v in proposals.info["from_above"]]])
            if "seat" in proposals.info:
                s = self._info(s, place_seat=s.info.get("place_seat", []) + [list(proposals.info["seat"])])
            if len(proposals) == 0:
                return self._finish(s, t, Outcome.NO_FEASIBLE_PLACE,
                                    f"every place candidate of {len(res.proposals)} puts the gripper or the "
                                    "held object below the floor")
            self._draw_poses("place_candidates", proposals.X_WG)
            t0 = time.perf_counter()
            plan, index, approach, rejections, turn = self._plan_place(context, s, proposals)
            s = self._add_time(s, "planning", time.perf_counter() - t0)
            refused = self._refused_off_peg(plan, index, s)
            if refused is not None:
                rejections, plan = [*rejections, refused], None
            s = self._info(s, place_rejections=[r.describe() for r in rejections],
                           place_template_energy=proposals.info.get("template_energy"))
            if plan is None:
                reason = f"no place candidate of {len(proposals)} had a plan: {_describe(tuple(rejections))}"
                if s.regrasps >= cfg.max_regrasps:
                    return self._finish(s, t, Outcome.NO_FEASIBLE_PLACE, reason)
                t0 = time.perf_counter()
                back = self._put_back_plan(context, s)
                s = self._add_time(s, "planning", time.perf_counter() - t0)
                if isinstance(back, Rejection):
                    return self._finish(s, t, Outcome.NO_FEASIBLE_PLACE, f"{reason}; putting it back: {back.describe()}")
                s = self._info(s, put_backs=s.info.get("put_backs", []) + [reason])
                return self._goto(s, P.EXECUTE_PLACE, t, plan=back, plan_sent=t, proposal_request=None,
                                  putting_back=True, regrasps=s.regrasps + 1,
                                  grasps_tried=s.grasps_tried + (s.pick_plan.key_pose("grasp").X_WG,))
            self._draw_plan("place_plan", plan, plan.key_pose("place").X_WG)
            s = self._info(s, place_index=index, place_approach_W=[round(float(v), 4) for v in approach],
                           place_X_WG=plan.key_pose("place").X_WG.tolist(), place_turn_deg=turn,
                           place_slide_m=plan.info.get("slide_m"), place_thread_m=plan.info.get("thread_m"),
                           place_post_slide_m=plan.info.get("post_slide_m"),
                           place_held_inside=plan.info.get("held_inside"), place_on_peg=plan.info.get("on_peg"),
                           place_preplace_m=round(float(np.linalg.norm(plan.key_pose("place").X_WG[:3, 3]
                                                                       - plan.key_pose("preplace").X_WG[:3, 3])), 4))
            return self._goto(s, P.EXECUTE_PLACE, t, proposals=proposals, plan=plan, plan_sent=t,
                              proposal_request=None)

        if s.phase is P.EXECUTE_PLACE:
            motion = self._motion(context, s, t)
            if motion == "stuck":
                return self._finish(s, t, Outcome.TIMEOUT, "the place motion did not finish")
            if motion == "running":
                return s
            if s.putting_back:
                return self._pick_again(s, t, putting_back=False, pick_plan=None)
            return self._finish(s, t, Outcome.SUCCESS, "placed, released and retreated")
        raise ValueError(f"unknown phase {s.phase}")

    # -- helpers ------------------------------------------------------------------------------------
    def _observation(self, context: Context, s: SupervisorState) -> Observation | None:
        obs = self._obs.Eval(context)
        if s.observation_request is None or obs.request_uid != s.observation_request.uid:
            return None
        return obs

    def _proposals(self, context: Context, s: SupervisorState) -> ProposalResult | None:
        res = self._props.Eval(context)
        if s.proposal_request is None or res.request_uid != s.proposal_request.uid:
            return None
        return res

    def _inspection_plan(self, context: Context) -> Plan | None:
        """A joint motion to the inspection pose, gripper kept closed; None when unreachable."""
        planner, cfg = self.planner, self.planner.config
        q = np.asarray(self._q_cmd.Eval(context), dtype=float)
        X_target = inspection_pose(planner.model.X_WG(q))
        res = planner.ik.solve(X_target, q, check_held=False)
        if not res.success:
            return None
        wp = np.stack([q, res.q])
        chk = check_path(planner.model, wp, cloud=None, resolution=cfg.check_resolution, check_held=False)
        if not chk.free:
            return None
        path = time_parameterize(wp, planner.limits, cfg.speed_fraction)
        hold = GripperAction(0.0, cfg.grasp_width_closed, cfg.grip_force)
        return Plan("inspect", (KeyPose("inspect", X_target, res.q),), (PlanSegment("inspect", 0.0, path, chk),),
                    (hold,), path.duration)

    def _plan_place(self, context: Context, s: SupervisorState, proposals: PoseProposals):
        """First (candidate, approach) with a place plan: (plan, index, approach_W, rejections, turn):
        each candidate as proposed, then, when it fails at the place pose itself, turned about the
        peg it would hang on (``place_turns_deg``; ``turn`` is the one planned [degrees], 0 if none).
        A (pose, approach) whose held object would run into a fixture (``place_max_inside``) is set
        aside; when no candidate has a plan without those, the candidates with one set aside are
        searched again, in order, with them allowed. Candidates marked ``info["from_above"]``, then
        ``info["seated"]``, are searched before the others (:func:`.candidate_pool.search_order`).
        When no candidate has a plan on a peg, the turnable ones are tried turned by ``place_last_turns_deg``. With ``place_need_peg``,
        a plan at which the held object meets no peg is returned only when no other candidate has one."""
        planner, cfg = self.planner, self.config
        q_cmd = np.asarray(self._q_cmd.Eval(context), dtype=float)
        q_meas = np.asarray(self._q_meas.Eval(context), dtype=float)
        held = s.pick_plan.held_object_xyz_G if s.pick_plan is not None else np.zeros((0, 3))
        if len(held):
            planner.model.attach_object(held)
        try:
            cloud = planner.obstacle_cloud(s.scene.xyz, q_meas)
        finally:
            planner.model.detach_object()
        # "approach_W": exact directions (a scripted proposer); "approach_hint_W": directions to
        # search around (a learned proposer's demonstrated approach); neither: the fixed sweep.
        exact = proposals.info.get("approach_W")
        hint = exact if exact is not None else proposals.info.get("approach_hint_W")
        if hint is not None:
            hint = np.broadcast_to(np.asarray(hint, dtype=float).reshape(-1, 3), (len(proposals), 3))
        unlike = self._unlike_demos(proposals)
        limit = cfg.place_max_inside  # no grasp cloud: nothing is counted, nothing set aside
        search = _PlaceSearch(planner, q_cmd, held, cloud, s.grasp.xyz if s.grasp is not None else None)
        fitted = None  # the held body, for the body test and the hole
        if (cfg.place_min_body_radii is not None or cfg.place_thread_hole) and s.grasp is not None:
            fitted = fit_body(beyond_fingers(s.grasp.xyz, margin=BODY_MARGIN))
        hole = fit_hole(s.grasp.xyz, fitted) if cfg.place_thread_hole and fitted is not None else None
        body = fitted if cfg.place_min_body_radii is not None else None
        rejections, tried, set_aside = [], False, []
        no_peg = None  # with ``place_need_peg``: the first plan meeting no peg, returned when nothing else has one
        # releases from above first, then seated ones (search_order), each group in rank order
        order = candidate_pool.search_order(proposals)
        t0 = time.perf_counter()
        for k, i in enumerate(order):
            X = proposals.X_WG[i]
            if i in unlike:
                rejections.append(unlike[i])
                continue
            if tried and planner.budget_spent(t0):
                rejections.extend(unlike.get(j) or planner.budget_rejections([j], t0)[0] for j in order[k:])
                break
            tried = True
            h = None if hint is None else hint[i]
            found, aside = self._plan_candidate(search, i, X, h, exact is not None, held, s, limit, rejections, body,
                                                hole)
            if found is not None and self._needs_a_peg(found[0]):
                no_peg = no_peg or (found, i)
            elif found is not None:
                return found[0], i, found[1], rejections, found[2]
            if aside:
                set_aside.append((i, X, h))
        for i, X, h in set_aside:
            if planner.budget_spent(t0):
                break
            found, _ = self._plan_candidate(search, i, X, h, exact is not None, held, s, None, rejections,
                                            hole=hole, off_peg=True)
            if found is not None and self._needs_a_peg(found[0]):
                no_peg = no_peg or (found, i)
            elif found is not None:
                return found[0], i, found[1], rejections, found[2]
        turnable = [i for i in order if i < cfg.place_turn_candidates and i not in unlike]
        for i in turnable if cfg.place_last_turns_deg and exact is None else ():
            if planner.budget_spent(t0):
                break
            found, _ = self._plan_candidate(search, i, proposals.X_WG[i], None if hint is None else hint[i], False,
                                            held, s, limit, [], body, hole, turns=cfg.place_last_turns_deg)
            if found is not None and found[2] and not self._needs_a_peg(found[0]):
                return found[0], i, found[1], rejections, found[2]
        if no_peg is not None:
            (plan, u, turn), i = no_peg
            return plan, i, u, rejections, turn
        return None, -1, np.zeros(3), rejections, 0.0

    def _needs_a_peg(self, plan: Plan) -> bool:
        """Whether ``plan`` lets the held object go meeting no peg with ``place_need_peg`` set."""
        return self.config.place_need_peg and plan.info.get("on_peg") is False

    def _refused_off_peg(self, plan: Plan | None, index: int, s: SupervisorState) -> Rejection | None:
        """Why ``plan`` is not executed (``place_need_peg``: it lets the held object go meeting no
        peg while a regrasp is left), or None."""
        if plan is None or not self._needs_a_peg(plan) or s.regrasps >= self.config.max_regrasps:
            return None
        return Rejection(RejectReason.NO_FIXTURE, "place", "the held object meets no peg at the only "
                         "releases with a plan", None, index)

    def _plan_candidate(self, search: _PlaceSearch, i: int, X: np.ndarray, hint: np.ndarray | None, exact: bool,
                        held: np.ndarray, s: SupervisorState, limit: int | None, rejections: list,
                        body: Body | None = None, hole: Hole | None = None, off_peg: bool = False,
                        turns: tuple[float, ...] | None = None):
        """Search one place candidate (approaches, then ``turns``, by default ``place_turns_deg``):
        ``((plan, approach_W, turn) or None,
        whether it was set aside: a (pose, approach) for more than ``limit`` points inside a fixture,
        an approach off the peg it meets (``place_peg_cone_deg``, unless ``off_peg``), or, with the
        held object's ``body`` (:func:`.held_body.fit_body`), the peg through it)``.
        With the handle's ``hole`` (:func:`.held_body.fit_hole`) and a peg met, the candidate is
        first threaded on the peg and slid off the post (:func:`.held_body.thread_on_peg`). Rejections of the candidate as proposed are appended to
        ``rejections``."""
        cfg = self.config
        at_pose = aside = False  # at_pose: the candidate as proposed failed at the place pose itself
        turnable = not exact and i < cfg.place_turn_candidates
        axis = None
        if not exact and len(held) and (cfg.place_along_peg or hole is not None
                                        or (turnable and (cfg.place_turns_deg or cfg.place_slides_m))):
            axis = peg_axis(X, held, s.scene.xyz)
            axis = None if axis is None else refine_axis(axis, s.scene.xyz)
        thread_m = post_m = 0.0
        was_threaded = False
        thr = thread_on_peg(X, hole, axis, s.scene.xyz) if hole is not None and not exact else None
        if thr is not None:
            X, axis, thread_m, post_m, was_threaded = thr.X_WG, thr.peg, thr.thread_m, thr.post_m, True
        if body is not None and axis is not None:
            radii = peg_through_body(body, X, axis.point, axis.direction)
            if radii < cfg.place_min_body_radii:
                rejections.append(Rejection(RejectReason.COLLISION, _SET_ASIDE, f"the peg's axis passes "
                                            f"{radii:.2f} body radii from the held object's axis (fewer than "
                                            f"{cfg.place_min_body_radii:g}): through its body; searched again last",
                                            None, i))
                return None, True
        # along the peg towards its root (downwards: pegs rise towards the tip)
        along = None if axis is None else (axis.direction if axis.direction[2] <= 0 else -axis.direction)
        for turn, slide, X_t, h in self._release_poses(X, hint, axis, along, turnable, turns):
            moved = bool(turn or slide)
            if moved and not at_pose:
                break  # it failed on the way there, which turning the release does not change
            post_t = post_m if not moved else 0.0
            if turn and was_threaded:  # a turn moves the body, and where it swings
                X_t, post_t = off_post(X_t, hole, axis, s.scene.xyz)
            if exact:
                approaches = [h]
            elif along is not None and (moved or cfg.place_along_peg):
                others = [d for d in self._approaches(X_t, s, h, search) if float(d @ along) < _SAME_DIRECTION_COS]
                # a turned release: the peg's direction and the best other; as proposed: the peg's,
                # then every direction it would have had without it
                approaches = [along] + (others[: cfg.num_approaches - 1] if moved else others)
            else:
                approaches = self._approaches(X_t, s, h, search)
            if along is not None and cfg.place_peg_cone_deg is not None and not off_peg and not exact:
                cos_cone = np.cos(np.radians(cfg.place_peg_cone_deg))
                inside = [u for u in approaches if float(u @ along) >= cos_cone]
                aside |= len(inside) < len(approaches)
                approaches = inside
            for u in approaches:
                out, fresh = search.plan(X_t, u, limit)
                if (isinstance(out, Rejection) and out.where == "preplace" and out.reason is RejectReason.COLLISION
                        and cfg.place_peg_preplace is not None and along is not None and float(u @ along) > 0.999):
                    out, _ = search.plan(X_t, u, limit, cfg.place_peg_preplace)
                if isinstance(out, Plan):
                    out.info["on_peg"] = along is not None
                    out.info["slide_m"] = slide
                    out.info["thread_m"] = thread_m
                    out.info["post_slide_m"] = post_t
                    return (out, np.asarray(u), turn), aside
                aside |= out.where == _SET_ASIDE
                if not moved and fresh:  # the turns' own failures are not reported one by one
                    rejections.append(dataclasses.replace(out, index=i))
                if place_pose_rejection(out):  # no other direction can help this pose
                    at_pose = True  # read only before the first turn, i.e. for the candidate itself
                    break
        return None, aside

    def _release_poses(self, X_WG: np.ndarray, hint: np.ndarray | None, axis, along: np.ndarray | None,
                       turnable: bool, turns: tuple[float, ...] | None = None
                       ) -> list[tuple[float, float, np.ndarray, np.ndarray | None]]:
        """``(turn [degrees], slide [m], pose, approach hint)``: the candidate itself with ``hint``,
        then, when ``turnable`` and the held object meets a peg there (``axis``), its ``turns``
        about the peg and, for the default turns (``place_turns_deg``), its slides along it
        (``place_slides_m``), each with the peg's own direction ``along``
        as the hint. At a turned release the demonstration's direction, turned with it, no longer
        lies along the peg (87 degrees off it at the first release of mug default seed 535, where
        the peg's axis from the clouds was 5 degrees off)."""
        poses = [(0.0, 0.0, X_WG, hint)]
        if not turnable or axis is None:
            return poses
        slides = self.config.place_slides_m if turns is None else ()
        turns = self.config.place_turns_deg if turns is None else turns
        poses += [(float(a), 0.0, X_t, along) for a, X_t in zip(turns, turned(X_WG, axis, turns))]
        for d in slides:
            X_s = X_WG.copy()
            X_s[:3, 3] += d * axis.direction
            poses.append((0.0, float(d), X_s, along))
        return poses

    def _unlike_demos(self, proposals: PoseProposals) -> dict[int, Rejection]:
        """Rejections of the candidates whose template energy exceeds ``place_energy_ratio`` times
        the lowest of ``proposals`` (none without energies or a ratio)."""
        ratio, energy = self.config.place_energy_ratio, proposals.info.get("template_energy")
        if ratio is None or energy is None or len(energy) != len(proposals):
            return {}
        e = np.asarray(energy, dtype=float)
        lowest = float(e.min())
        return {int(i): Rejection(RejectReason.UNLIKE_DEMOS, "proposal", f"template energy {e[i]:.3g} > "
                                  f"{ratio:g} x the lowest, {lowest:.3g}", None, int(i))
                for i in np.flatnonzero(e > ratio * lowest)}

    def _put_back_plan(self, context: Context, s: SupervisorState) -> Plan | Rejection:
        """Release the held object ``put_back_height`` above where it was grasped, coming from above
        and opening as wide as the pick's approach."""
        X = s.pick_plan.key_pose("grasp").X_WG.copy()
        X[2, 3] += self.config.put_back_height
        q_cmd = np.asarray(self._q_cmd.Eval(context), dtype=float)
        return self.planner.plan_place(X, q_cmd, held_object_xyz_G=s.pick_plan.held_object_xyz_G,
                                       cloud_xyz_W=s.scene.xyz, opening=self.opening)

    def _away_from_tried(self, proposals: PoseProposals, tried: tuple) -> PoseProposals:
        """``proposals`` without those within ``regrasp_distance`` and ``regrasp_angle`` of a grasp in
        ``tried`` (order kept)."""
        if not tried:
            return proposals
        X = np.asarray(proposals.X_WG)
        keep = np.ones(len(X), dtype=bool)
        for X_t in tried:
            near = np.linalg.norm(X[:, :3, 3] - X_t[:3, 3], axis=1) < self.config.regrasp_distance
            cos = (np.einsum("kij,ij->k", X[:, :3, :3], X_t[:3, :3]) - 1.0) / 2.0
            keep &= ~(near & (np.arccos(np.clip(cos, -1.0, 1.0)) < self.config.regrasp_angle))
        return proposals if keep.all() else proposals.take(np.flatnonzero(keep))

    def _above_floor(self, proposals: PoseProposals, grasp_xyz_G: np.ndarray,
                     prefer: np.ndarray | None = None) -> tuple[PoseProposals, int]:
        """:func:`.candidate_pool.above_floor` with this supervisor's config and floor; ``prefer``
        (releases from above) is kept as ``info["from_above"]``."""
        return candidate_pool.above_floor(proposals, grasp_xyz_G, self.config, self.floor_z, prefer,
                                          None if prefer is None else {"from_above": prefer})

    def _from_above(self, proposals: PoseProposals) -> np.ndarray | None:
        """:func:`.candidate_pool.from_above` with ``place_down_cone_deg``."""
        return candidate_pool.from_above(proposals, self.config.place_down_cone_deg)

    def _seated(self, proposals: PoseProposals, grasp_xyz_G: np.ndarray, scene_xyz_W: np.ndarray) -> PoseProposals:
        """:func:`.candidate_pool.seated` with this supervisor's config and floor."""
        return candidate_pool.seated(proposals, grasp_xyz_G, scene_xyz_W, self.config, self.floor_z)

    def _approaches(self, X_WG: np.ndarray, s: SupervisorState, hint: np.ndarray | None,
                    search: _PlaceSearch) -> list[np.ndarray]:
        """Directions of the final placing motion to try at ``X_WG``: the least blocked of the fixed
        set; with a ``hint``, the least blocked around it first and the fixed set's best last (a
        pre-place pose along the hint may be out of reach). Kept in ``search`` (its clouds are
        fixed): a search asks again for the same pose when it comes back to a candidate."""
        key = (np.asarray(X_WG, dtype=np.float64).tobytes(), None if hint is None else np.asarray(hint).tobytes())
        if key not in search.approaches:
            search.approaches[key] = self._rank_approaches(X_WG, s, hint)
        return list(search.approaches[key])

    def _rank_approaches(self, X_WG: np.ndarray, s: SupervisorState, hint: np.ndarray | None) -> list[np.ndarray]:
        n, offset = self.config.num_approaches, self.planner.config.preplace_offset
        fixed = [d for d, _ in rank_approaches(X_WG, s.grasp.xyz, s.scene.xyz, offset=offset)]
        if hint is None:
            return fixed[:n]
        cone = [d for d, _ in rank_approaches(X_WG, s.grasp.xyz, s.scene.xyz, offset=offset,
                                              directions=directions_around(hint))]
        out = cone[: max(n - 1, 1)]
        if n > 1:
            out += [d for d in fixed if min(float(d @ u) for u in out) < _SAME_DIRECTION_COS][: n - len(out)]
        return out

    # -- drawing ------------------------------------------------------------------------------------
    def _draw_cloud(self, name: str, cloud: PointCloud) -> None:
        if self.meshcat is not None and len(cloud):
            from manip_system.viz.meshcat_draw import draw_cloud

            draw_cloud(self.meshcat, f"supervisor/{name}", cloud)

    def _draw_poses(self, name: str, X_WG: np.ndarray) -> None:
        if self.meshcat is not None:
            from manip_system.viz.meshcat_draw import draw_ranked_poses

            draw_ranked_poses(self.meshcat, f"supervisor/{name}", X_WG)

    def _draw_plan(self, name: str, plan: Plan, X_chosen: np.ndarray) -> None:
        if self.meshcat is None:
            return
        from pydrake.geometry import Rgba

        from manip_system.viz.meshcat_draw import draw_triad

        draw_triad(self.meshcat, f"supervisor/{name}/chosen", X_chosen, length=0.08, radius=0.003)
        _, q, _, _ = plan.sample_grid(0.05)
        p = self.planner.model.p_WG_batch(q)
        self.meshcat.SetLine(f"supervisor/{name}/path", p.T, 2.0, Rgba(1.0, 0.6, 0.0, 1.0))
