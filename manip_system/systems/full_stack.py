"""The full stack in one diagram: station (plant, controllers, cameras), observer, proposer, supervisor,
planner and the ruckig plan executor, and one episode run on it with physical success judged.

Wiring::

    station.{iiwa.position_measured, wsg.state_measured} ──> supervisor
    station.NAME.{depth,rgb,label}_image ──> observer ──observation──> supervisor
    supervisor ──observation_request──> observer
    supervisor ──proposal_request──> proposer ──proposals──> supervisor
    supervisor ──plan──> executor ──{iiwa.position, wsg.position, wsg.force_limit}──> station
    executor.{progress, iiwa.position} ──> supervisor

Exported: ``status`` (the supervisor's state) and ``plan``.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context, Diagram, DiagramBuilder

from manip_system.core.paths import SHIPPED_CHECKPOINTS
from manip_system.demos.scripted import task_planner_config
from manip_system.eval import success, targets
from manip_system.planning.collision import CollisionModel
from manip_system.planning.config import PlannerConfig
from manip_system.planning.executor import PlanExecutor
from manip_system.planning.planner import Planner
from manip_system.sim.conversions import to_matrix
from manip_system.sim.gripper_cloud import gripper_cloud
from manip_system.sim.objects import Bottle, Hanger, Mug, Tray
from manip_system.sim.scenario import Scenario
from manip_system.sim.station import Station, build_station
from manip_system.sim.tasks import GRASP_OPENING, TASK_OBJECTS
from manip_system.systems.observer import Observer
from manip_system.systems.proposer import PoseProposer, Proposer
from manip_system.systems.supervisor import (
    TIMING_KEYS,
    Outcome,
    Phase,
    Supervisor,
    SupervisorState,
)
from manip_system.systems.supervisor_config import SupervisorConfig

#: The shipped pick and place checkpoints, ``{task}_{stage}.pt``.
CHECKPOINTS = SHIPPED_CHECKPOINTS
#: Minimum lift for pick success [m] and time the object must stay held [s] (issue 7).
MIN_LIFT, MIN_HOLD = 0.08, 1.0
#: Time after the supervisor finishes (release and retreat done) before the place is judged [s].
SETTLE_AFTER_PLACE = 3.0


@dataclass
class FullStack:
    """A built full stack, with a simulator ready for one episode.

    Attributes:
        diagram: the root diagram (subsystems "station", "observer", "proposer", "supervisor", "executor").
        station: the station (plant, objects, cameras).
        supervisor, proposer, observer, executor: the systems.
        planner: the planner the supervisor uses.
        task: task name (from the scenario).
        simulator: a Simulator of ``diagram``; ``context`` its root context.
        meshcat: the Meshcat instance, if any.
    """

    diagram: Diagram
    station: Station
    supervisor: Supervisor
    proposer: PoseProposer
    observer: Observer
    executor: PlanExecutor
    planner: Planner
    task: str
    simulator: Simulator
    context: Context
    meshcat: Any = None
    extras: dict = field(default_factory=dict)

    @property
    def plant_context(self) -> Context:
        return self.station.plant.GetMyMutableContextFromRoot(self.context)

    def status(self) -> SupervisorState:
        """The supervisor's current state."""
        return self.supervisor.status(self.supervisor.GetMyContextFromRoot(self.context))

    def X_WO(self, name: str) -> np.ndarray:
        """Ground-truth pose of object ``name`` (for judging and test stubs only, never the supervisor)."""
        return success.base_body_pose(self.station.plant, self.plant_context, self.station.objects[name])

    def X_WG(self) -> np.ndarray:
        """Ground-truth pose of the gripper frame G."""
        from manip_system.core.frames import X_BG

        plant = self.station.plant
        body = plant.GetBodyByName("body", self.station.robot.wsg)
        return to_matrix(plant.EvalBodyPoseInWorld(self.plant_context, body)) @ X_BG


#: Most a bottle pick candidate is backed off along -z_G when its fingertips would close on the
#: bottle's shoulder under the cap (``PlannerConfig.grasp_tip_backoff``) [m].
BOTTLE_GRASP_TIP_BACKOFF = 0.03


#: Finger separation a bottle release opens to (``PlannerConfig.release_width``) [m]: the WSG fully
#: open. Opened to the 9 cm of the pick's approach, 3 bottles of 250 (all splits, at f327d94) held
#: without slipping and released within 1.2 cm and 1.2 degrees of a valid release leaned on a finger,
#: were lifted by it on the retreat and toppled; released fully open, all three stood.
BOTTLE_RELEASE_WIDTH = 0.107

#: Bottle pick candidates still this far [m] off the middle of the points between the pads once
#: centred are planned after the others (``SupervisorConfig.pick_off_center``).
BOTTLE_PICK_OFF_CENTER = 0.005


#: How much further back along the placing motion [m] a mug's transport first tries to reach its
#: pre-place from (``PlannerConfig.place_lead_in``). Traced, a learned mug (default seed 512) reached its pre-place
#: from the side and its handle caught the peg's tip. With 5 cm, against c2b4fda on the same seeds
#: (50 a split): default 50/50 (+1/-0), unseen instances 43/50 (+3/-0), unseen poses 50/50 and
#: unseen clutter 50/50 (unchanged), all combined 39/50 (+1/-0).
MUG_PLACE_LEAD_IN = 0.05


def default_planner_config(task: str) -> PlannerConfig:
    """The planner settings of learned episodes of ``task``: those of the scripted episodes, for the
    mug no release turned 180 degrees about z_G (``try_flipped_place``: the WSG is symmetric about
    z_G, a mug held by its rim is not, and turned so it would be let go about two radii away; at mug
    all-combined seed 603 it was, 21 cm beside the peg) and the pre-place reached along the peg
    (``place_lead_in``, :data:`MUG_PLACE_LEAD_IN`), and for the bottle the pick candidates
    backed off the shoulder (``grasp_tip_backoff``) and releases opened fully (``release_width``)."""
    config = task_planner_config(task)
    if task == "mug_on_hanger":
        config = dataclasses.replace(config, try_flipped_place=False, place_lead_in=MUG_PLACE_LEAD_IN)
    if task == "bottle_on_tray":
        config = dataclasses.replace(config, grasp_tip_backoff=BOTTLE_GRASP_TIP_BACKOFF,
                                     release_width=BOTTLE_RELEASE_WIDTH)
    return config


#: Most points of the inspected mug cloud allowed inside a fixture on the way into a release
#: (``SupervisorConfig.place_max_inside``). At the executed releases of 69 learned mug episodes
#: (default and unseen instances at c86c1af, one grasp, no turn) the 47 placed had at most 28
#: points inside, 6 of the 22 not placed 34 to 94. A limit of 9 (it set aside 6 of the placed
#: releases and 17 of the others) took mug default from 44/50 to 42/50: the releases searched
#: instead missed the peg more often than the ones set aside.
MUG_PLACE_MAX_INSIDE = 30


#: Releases from above first, for the mug (``SupervisorConfig.place_down_cone_deg``): its 10
#: demonstrations release with z_G 14-24 degrees from straight down. At the executed releases of 99
#: learned mug episodes before the cone (default and all combined, with a 3000-step place model),
#: those within 60 degrees of down placed 61 of 80, the others 4 of 19 (most of them the mug
#: threaded upside down, the gripper under it).
MUG_PLACE_DOWN_CONE_DEG = 60.0

#: A mug release at which the peg's axis passes fewer than this many body radii from the mug's axis
#: is set aside (``SupervisorConfig.place_min_body_radii``). At the executed releases of three
#: learned mug default episodes that missed the peg at b19dfd2, the peg ran 0.36 (527) and 0.23
#: (546) radii from it as found from the clouds (0.38 and 0.08 by ground truth; 510's met no peg in
#: the clouds, 0.61 by ground truth); of 16 unseen-instance ones
#: (700-715), only 2 lay under 0.5 (placed: 700 at 0.39, whose every candidate lay under it; not:
#: 714 at 0.33).
MUG_PLACE_MIN_BODY_RADII = 0.5

#: Slides of a mug release along its peg [m] tried after its turns (``SupervisorConfig.place_slides_m``):
#: on mug default (seeds 500-549) they placed 516, whose releases all had the fingers 2-19 mm
#: into the hanger, with its first candidate slid 2 cm, and changed no other episode.
MUG_PLACE_SLIDES_M = (0.01, -0.01, 0.02, -0.02)


#: Thread each mug release on the peg by the handle's hole fitted to the grasp cloud
#: (``SupervisorConfig.place_thread_hole``). On 16 captured unseen-instance place observations
#: (700-715) the fitted hole lay a median 3.1 mm from the true one (axis 2.4 degrees); the peg's
#: true axis passed through the hole at 8 of the 42 top-three releases that met a peg as proposed,
#: at all 42 threaded.
MUG_PLACE_THREAD_HOLE = True

#: Mug releases on a peg are approached within this many degrees of the peg first
#: (``SupervisorConfig.place_peg_cone_deg``): over the 250 learned mug episodes at c3bc1a7, 2 of the
#: 9 threaded releases approached 60 degrees or more off the true peg axis placed the mug, 199 of
#: the 205 within 10 degrees did.
MUG_PLACE_PEG_CONE_DEG = 45.0

#: A mug approach along the peg whose pre-place collides is planned again from this far back [m]
#: (``SupervisorConfig.place_peg_preplace``): 4 of those 9 had left the peg's direction because the
#: held mug, 10 cm back along it, still touched the peg's tip.
MUG_PLACE_PEG_PREPLACE = 0.16

#: Turns of a mug release about its peg [degrees] tried once no candidate has a plan on a peg
#: (``SupervisorConfig.place_last_turns_deg``). Tried right after the usual ±45 (a patch), they
#: placed all combined 628 (turned -75) and unseen instances 705 (turned 90, after its put-back); at
#: all combined 608 the mug turned -75 fell to the table.
MUG_PLACE_LAST_TURNS_DEG = (60.0, -60.0, 75.0, -75.0, 90.0, -90.0)

#: Times a mug is put back and picked again when no release has a plan (``SupervisorConfig.max_regrasps``,
#: 1 by default). A second put-back placed all combined 628, after its first grasp and its second had
#: left every release out of reach, and changed no other episode's outcome in the five splits (at
#: 9a08552, 2026-12-24); it costs the episodes that use it another pick and place search: 628 took
#: 43 s and 618, still without a plan, 32 s against 24 and 22 s, on a machine that ran the test
#: suite in 219 s (on one 2.5 times slower, about 25 s more per put-back).
MUG_MAX_REGRASPS = 2


def default_supervisor_config(task: str) -> SupervisorConfig:
    """The supervisor settings of learned episodes of ``task``: ``SupervisorConfig``'s defaults, and
    for the mug the threading test on the way into a release (``place_max_inside``), releases
    from above first (``place_down_cone_deg``), releases that would run the peg through the body set
    aside (``place_min_body_radii``), slides along the peg after the turns (``place_slides_m``) and
    approaches along the peg first, from further back when the usual pre-place touches it
    (``place_peg_cone_deg``, ``place_peg_preplace``) and releases that meet no peg planned last
    and not let go while a regrasp is left (``place_need_peg``: at e278d0e, on the 10 learned mug
    episodes of 250 that let go of one, 4 gained, 717, 723, 618, 641, and 2 lost, 725, 730) and
    turns up to 90 degrees once nothing else has a plan (``place_last_turns_deg``) and two
    put-backs rather than one (``max_regrasps``), for
    the bottle the release seated on the tray's floor (``place_seat``) and the pick candidates
    left off the middle of the pads planned last (``pick_off_center``)."""
    if task == "mug_on_hanger":
        return SupervisorConfig(place_max_inside=MUG_PLACE_MAX_INSIDE, place_down_cone_deg=MUG_PLACE_DOWN_CONE_DEG,
                                place_min_body_radii=MUG_PLACE_MIN_BODY_RADII, place_slides_m=MUG_PLACE_SLIDES_M,
                                place_thread_hole=MUG_PLACE_THREAD_HOLE, place_peg_cone_deg=MUG_PLACE_PEG_CONE_DEG,
                                place_peg_preplace=MUG_PLACE_PEG_PREPLACE, place_need_peg=True,
                                place_last_turns_deg=MUG_PLACE_LAST_TURNS_DEG, max_regrasps=MUG_MAX_REGRASPS)
    return SupervisorConfig(place_seat=True, pick_off_center=BOTTLE_PICK_OFF_CENTER)


def station_planner(station: Station, config: PlannerConfig) -> Planner:
    """The planner of ``station``'s iiwa and WSG, with ``config``."""
    return Planner(CollisionModel(station.diagram, station.plant, station.scene_graph, iiwa=station.robot.iiwa,
                                  wsg=station.robot.wsg, config=config))


def build_full_stack(
    scenario: Scenario,
    *,
    pick_proposer: Proposer,
    place_proposer: Proposer,
    planner_config: PlannerConfig | None = None,
    supervisor_config: SupervisorConfig | None = None,
    meshcat: Any = None,
    num_candidates: int = 10,
    seed: int = 0,
) -> FullStack:
    """Build the whole pick-and-place diagram for ``scenario`` (its ``task`` picks the objects).

    Args:
        scenario: a task scenario (e.g. ``sample_task_scenario(task, seed, split)``) with cameras.
        pick_proposer, place_proposer: objects with ``propose(scene, grasp, num_samples, seed)``
            (``PoseModel``), returning ``PoseProposals``.
        planner_config: planner settings (default :func:`default_planner_config`).
        supervisor_config: supervisor settings (default :func:`default_supervisor_config`; ``num_candidates`` and
            ``seed`` below override its fields).
        meshcat: a Meshcat instance to draw the scene, clouds, candidates and plans in.
        num_candidates: K candidates per proposal.
        seed: base seed of the proposals.

    Returns:
        A :class:`FullStack` with an initialised simulator (call :func:`run_episode`).
    """
    task = scenario.task
    if task not in TASK_OBJECTS:
        raise ValueError(f"scenario {scenario.name!r} has task {task!r}; expected one of {sorted(TASK_OBJECTS)}")
    if not scenario.cameras:
        raise ValueError(f"scenario {scenario.name!r} has no cameras; the full stack needs them")
    planner_config = planner_config or default_planner_config(task)
    sup_cfg = supervisor_config or default_supervisor_config(task)
    sup_cfg = dataclasses.replace(sup_cfg, num_candidates=num_candidates, seed=seed)

    station = build_station(scenario, meshcat=meshcat)
    builder = DiagramBuilder()
    st = builder.AddNamedSystem("station", station.diagram)
    q0 = np.asarray(scenario.q0, dtype=float)
    executor = builder.AddNamedSystem("executor", PlanExecutor(
        q0, period=scenario.time_step, initial_width=scenario.wsg_opening, initial_force=planner_config.grip_force))
    for port in ("iiwa.position", "wsg.position", "wsg.force_limit"):
        builder.Connect(executor.GetOutputPort(port), st.GetInputPort(port))
    observer = builder.AddNamedSystem("observer", Observer.for_station(station))
    for cam in station.cameras:
        for kind in ("depth_image", "rgb_image", "label_image"):
            builder.Connect(st.GetOutputPort(f"{cam.name}.{kind}"), observer.GetInputPort(f"{cam.name}.{kind}"))
    proposer = builder.AddNamedSystem("proposer", PoseProposer(pick_proposer, place_proposer))

    planner = station_planner(station, planner_config)
    opening = GRASP_OPENING[task]
    grasp_pick = gripper_cloud(station.plant, station.scene_graph, station.robot.wsg, opening)
    supervisor = builder.AddNamedSystem("supervisor", Supervisor(
        planner, grasp_pick, opening=opening, config=sup_cfg, meshcat=meshcat, floor_z=scenario.table.top_z))
    builder.Connect(st.GetOutputPort("iiwa.position_measured"), supervisor.GetInputPort("iiwa.position_measured"))
    builder.Connect(st.GetOutputPort("wsg.state_measured"), supervisor.GetInputPort("wsg.state_measured"))
    builder.Connect(executor.GetOutputPort("iiwa.position"), supervisor.GetInputPort("iiwa.position_commanded"))
    builder.Connect(executor.GetOutputPort("progress"), supervisor.GetInputPort("progress"))
    builder.Connect(observer.GetOutputPort("observation"), supervisor.GetInputPort("observation"))
    builder.Connect(proposer.GetOutputPort("proposals"), supervisor.GetInputPort("proposals"))
    builder.Connect(supervisor.GetOutputPort("observation_request"), observer.GetInputPort("observation_request"))
    builder.Connect(supervisor.GetOutputPort("proposal_request"), proposer.GetInputPort("proposal_request"))
    builder.Connect(supervisor.GetOutputPort("plan"), executor.GetInputPort("plan"))
    builder.ExportOutput(supervisor.GetOutputPort("status"), "status")
    builder.ExportOutput(supervisor.GetOutputPort("plan"), "plan")
    diagram = builder.Build()
    diagram.set_name(f"full_stack[{scenario.name}]")
    simulator = Simulator(diagram)
    simulator.set_target_realtime_rate(0.0)
    simulator.Initialize()
    return FullStack(diagram, station, supervisor, proposer, observer, executor, planner, task, simulator,
                     simulator.get_mutable_context(), meshcat)


def run_episode(
    full_stack: FullStack,
    *,
    timeout_s: float = 90.0,
    settle_s: float = SETTLE_AFTER_PLACE,
    poll_s: float = 0.05,
    callback: Callable[[FullStack, SupervisorState], None] | None = None,
) -> dict[str, Any]:
    """Simulate until the supervisor is done (or ``timeout_s`` of simulated time), then judge.

    Pick success (:class:`PickJudge`): the object rose at least :data:`MIN_LIFT` and moved < 1 cm
    relative to G, held at least :data:`MIN_HOLD`, between the end of the pick motion and the place
    proposal, judged for every grasp lifted; after a put-back the episode's pick is the later grasp's.
    Place success (``eval.success``): 3 s after the supervisor finishes, the mug hangs on the hanger /
    the bottle stands upright on the tray. Judging uses ground truth; the supervisor does not.

    Args:
        full_stack: a freshly built stack (an episode runs once per build).
        timeout_s: simulated-time limit [s].
        settle_s: simulated time after the supervisor finishes before the place is judged [s].
        poll_s: how often the supervisor's status is looked at [s].
        callback: called with (full_stack, status) at every poll (tests use it to disturb the episode).

    Returns:
        A JSON-ready dict: ``success``, ``pick_success``, ``place_success``, ``outcome`` (an
        :class:`Outcome` value), ``reason``, ``timings`` (wall seconds: ``perception``, ``proposal``,
        ``planning``, ``execution``, ``judging``, ``total``), ``sim_seconds``, ``phases`` (simulated
        time of every phase change), ``pick_check``/``place_check`` (measured values; ``pick_checks``:
        every lifted grasp's, in order), ``place_error``
        (ground truth: the released candidate, as proposed, against the nearest valid release,
        :func:`_place_error`), ``executed_place_error`` (the same for the release as executed: threaded,
        turned, slid and flipped as planned; it tells a release that missed its target from one that
        reached it and still did not hold), ``info``.
    """
    if full_stack.extras.get("episode_run"):
        raise ValueError("this full stack already ran an episode; build a new one")
    full_stack.extras["episode_run"] = True
    t_wall = time.perf_counter()
    sim, stack = full_stack.simulator, full_stack
    obj_name, target_name = TASK_OBJECTS[stack.task]
    X_GO_place = None
    judge = PickJudge(lambda: stack.X_WO(obj_name), stack.X_WG)
    status = stack.status()
    while not status.done and sim.get_context().get_time() < timeout_s:
        sim.AdvanceTo(min(sim.get_context().get_time() + poll_s, timeout_s))
        status = stack.status()
        judge.update(status.attempt, status.phase, sim.get_context().get_time())
        if status.phase is Phase.EXECUTE_PLACE and not status.putting_back and X_GO_place is None:
            X_GO_place = np.linalg.inv(stack.X_WG()) @ stack.X_WO(obj_name)  # held as it is placed
        elif status.phase in (Phase.OBSERVE_PICK, Phase.PROPOSE_PICK):
            X_GO_place = None  # put back: a new grasp
        if callback is not None:
            callback(stack, status)
    outcome, reason = status.outcome, status.reason
    if not status.done:
        outcome, reason = Outcome.TIMEOUT, f"episode not finished after {timeout_s:.0f} s (in {status.phase.value})"
    t_judge = time.perf_counter()
    pick_check = judge.result(sim.get_context().get_time())
    place_check = None
    if outcome is Outcome.SUCCESS:
        sim.AdvanceTo(sim.get_context().get_time() + settle_s)
        place_check = _place_check(stack, obj_name, target_name)
    pick_ok = bool(pick_check is not None and pick_check.ok)
    place_ok = bool(pick_ok and place_check is not None and place_check.ok)
    timings = {k: round(status.timings[k], 4) for k in TIMING_KEYS}
    timings["judging"] = round(time.perf_counter() - t_judge, 4)
    timings["total"] = round(time.perf_counter() - t_wall, 4)
    if outcome is Outcome.SUCCESS and not place_ok:
        reason = f"executed, but {'pick' if not pick_ok else 'place'} failed: " + (
            (pick_check.reason if pick_check is not None else "no pick check") if not pick_ok else place_check.reason)
    return {
        "task": stack.task,
        "scenario": stack.station.scenario.name,
        "success": pick_ok and place_ok,
        "pick_success": pick_ok,
        "place_success": place_ok,
        "outcome": outcome.value,
        "reason": reason,
        "timings": timings,
        "sim_seconds": round(sim.get_context().get_time(), 3),
        "phases": [list(p) for p in status.log],
        "pick_check": None if pick_check is None else {"reason": pick_check.reason, **pick_check.values},
        "pick_checks": [{"reason": c.reason, **c.values} for c in judge.checks],
        "place_check": None if place_check is None else {"reason": place_check.reason, **place_check.values},
        "place_error": _place_error(stack, X_GO_place, _released_candidate(status)),
        "executed_place_error": _place_error(stack, X_GO_place, status.info.get("place_X_WG")),
        "info": _jsonable({**status.info, "grasp_attempts": status.attempt,
                           "proposer_calls": stack.proposer.num_calls}),
    }


class PickJudge:
    """Judges the pick of every grasp an episode lifts, from ground-truth poses polled during it.

    An attempt begins when the supervisor's attempt count changes (the first observation, a new one
    after a failed grasp, or after a put-back); the object's pose then is where its lift is measured
    from. The grasp counts as lifted when its inspection begins (G to object recorded then) and is
    judged when the place is proposed, or when the next attempt or the episode ends first. The
    episode's pick is the last grasp judged: the one its place was made with.

    Args:
        X_WO: returns the object's current pose [4, 4].
        X_WG: returns the gripper's current pose [4, 4].
    """

    _LIFTED = (Phase.INSPECT, Phase.OBSERVE_PLACE, Phase.PROPOSE_PLACE)
    _JUDGED = (Phase.PROPOSE_PLACE, Phase.EXECUTE_PLACE, Phase.DONE)

    def __init__(self, X_WO: Callable[[], np.ndarray], X_WG: Callable[[], np.ndarray]):
        self._X_WO, self._X_WG = X_WO, X_WG
        self.checks: list[success.Check] = []
        self._attempt = 0
        self._X_WO_start = self._X_GO_lifted = None
        self._t_lifted = 0.0

    def update(self, attempt: int, phase: Phase, t: float) -> None:
        """Look at the episode at simulated time ``t`` [s] (the supervisor's attempt count and phase)."""
        if attempt != self._attempt:
            self._judge(t)
            self._attempt, self._X_WO_start, self._X_GO_lifted = attempt, self._X_WO(), None
        if self._X_WO_start is None:
            return
        if self._X_GO_lifted is None and phase in self._LIFTED:
            self._X_GO_lifted, self._t_lifted = np.linalg.inv(self._X_WG()) @ self._X_WO(), t
        if phase in self._JUDGED:
            self._judge(t)

    def result(self, t: float) -> success.Check | None:
        """The episode's pick check (a lifted grasp not yet judged is judged at ``t``); None if none was lifted."""
        self._judge(t)
        return self.checks[-1] if self.checks else None

    def _judge(self, t: float) -> None:
        if self._X_GO_lifted is None or self._X_WO_start is None:
            return
        X_WO = self._X_WO()
        self.checks.append(success.lifted_and_held(
            self._X_WO_start, X_WO, self._X_GO_lifted, np.linalg.inv(self._X_WG()) @ X_WO,
            min_lift=MIN_LIFT, held_s=t - self._t_lifted, min_hold=MIN_HOLD))
        self._X_WO_start = None  # judged once; the next attempt starts anew


def _place_check(stack: FullStack, obj: str, target: str) -> success.Check:
    station = stack.station
    if stack.task == "mug_on_hanger":
        query = station.diagram.GetOutputPort("query_object").Eval(
            station.diagram.GetMyContextFromRoot(stack.context))
        return success.mug_hangs(station.plant, stack.plant_context, query, station.objects[obj], target)
    tray = station.object_models[target]
    return success.bottle_upright_on_tray(stack.X_WO(obj), stack.X_WO(target) @ tray.X_OS,
                                          tuple(tray.inner_half_extents))


def _released_candidate(status: SupervisorState) -> np.ndarray | None:
    """The place candidate released, as proposed and seated (``SupervisorConfig.place_seat``) but
    before a turn about the peg, a slide along it or the planner's 180-degree flip of G; None when
    no place plan was executed."""
    i = status.info.get("place_index")
    if i is None or status.proposals is None or status.proposals.stage != "place":
        return None
    return np.asarray(status.proposals.X_WG[i])


def _place_error(stack: FullStack, X_GO: np.ndarray | None, X_WG: np.ndarray | None) -> dict[str, float] | None:
    """Ground truth: the released candidate ``X_WG`` against the nearest valid release of the
    object held as ``X_GO`` (:mod:`manip_system.eval.targets`); None without a release or for an
    object from a model file (no semantic frames)."""
    if X_GO is None or X_WG is None:
        return None
    obj_name, target_name = TASK_OBJECTS[stack.task]
    models = stack.station.object_models
    obj, target, X_WT = models[obj_name], models[target_name], stack.X_WO(target_name)
    X_WG = np.asarray(X_WG, dtype=float)
    if isinstance(obj, Mug) and isinstance(target, Hanger):
        e = targets.mug_place_error(obj, target, X_WT, X_GO, X_WG)
    elif isinstance(obj, Bottle) and isinstance(target, Tray):
        e = targets.bottle_place_error(obj, target, X_WT, X_GO, X_WG)
    else:
        return None
    out = {"position_m": round(e.position, 4), "angle_deg": round(float(np.degrees(e.angle)), 2), "mode": e.mode,
           "within_tolerance": bool(e.ok)}
    if isinstance(obj, Bottle):  # where the error lies: the base's height above the plate, and where on it
        X_SO = targets.bottle_in_tray_frame(target, X_WT, X_GO, X_WG)
        out["base_in_tray_m"] = [round(float(v), 4) for v in X_SO[:3, 3]]
    return out


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x


#: The pick refinement each task's full stack uses unless told otherwise: both alternate refined
#: and sampled grasps. The mug's five splits placed 235 of 250 that way against 232 with the
#: sampled ones alone (44 against 42 of 50 on all combined; the README's "Measured"); the bottle's,
#: once a refined grasp that fits badly was sampled again (c783001), 239 against 237, all combined
#: 46 against 44: two episodes that had no grasp to plan placed (docs/measured.md).
DEFAULT_REFINE_PICKS = {"mug_on_hanger": "alternate", "bottle_on_tray": "alternate"}


#: The place refinement each task's full stack uses unless told otherwise: none. The place
#: models refine their releases on the demonstrations' arrangements (learning/arrangements.py,
#: which took the offline top-1 to the targets on default scenes), but the stack seats bottle
#: releases and threads mug releases on the peg itself: with refined ones the mug's all combined
#: placed 42 of 50 (`--refine-places`, at 8a0ed2f) and the bottle's 41 of 50, against 44 and 44 of 50
#: unrefined on another machine; with the bottle's far end matched (f350d2f), its five splits placed
#: 236 of 250 refined against 237 unrefined, all combined 42 against 44 (docs/measured.md); with
#: the mug's handle and peg fitted (0d1caf3), the mug's all combined placed 43 of 50 refined against
#: 45 unrefined, the supervisor threading the refined releases again.
DEFAULT_REFINE_PLACES = {"mug_on_hanger": "off", "bottle_on_tray": "off"}


def pick_refinement(task: str, refine_picks: bool | str | None) -> str:
    """The pick refinement mode (``"off"``, ``"ranked"`` or ``"alternate"``) that ``refine_picks``
    asks for on ``task``: None is the task's :data:`DEFAULT_REFINE_PICKS`, True ``"ranked"``,
    False ``"off"``.

    Raises:
        ValueError: an unknown mode.
    """
    return _refinement(DEFAULT_REFINE_PICKS, task, refine_picks)


def place_refinement(task: str, refine_places: bool | str | None = None) -> str:
    """The place refinement mode that ``refine_places`` asks for on ``task``, as
    :func:`pick_refinement` (None: the task's :data:`DEFAULT_REFINE_PLACES`)."""
    return _refinement(DEFAULT_REFINE_PLACES, task, refine_places)


def _refinement(defaults: dict[str, str], task: str, requested: bool | str | None) -> str:
    from manip_system.learning.pose_model import refine_mode

    return defaults.get(task, "off") if requested is None else refine_mode(requested)


def run_learned_episode(
    task: str,
    seed: int = 0,
    *,
    split: str = "default",
    checkpoints: str | Path | None = None,
    meshcat: Any = None,
    record: str | Path | None = None,
    num_candidates: int = 10,
    threads: int = 1,
    object_file: str | Path | None = None,
    refine_picks: bool | str | None = None,
    refine_places: bool | str | None = None,
) -> dict[str, Any]:
    """One complete episode with the shipped (or given) pick and place checkpoints.

    Args:
        task: "mug_on_hanger" or "bottle_on_tray".
        seed: scene seed; split: scene distribution (``manip_system.sim.tasks.SPLITS``).
        checkpoints: folder holding ``{task}_pick.pt`` and ``{task}_place.pt`` (default:
            ``models/checkpoints``).
        meshcat: a Meshcat instance to draw in; record: write a standalone HTML recording there.
        num_candidates: K candidates per proposal.
        threads: torch CPU threads for the proposer (one is fastest on a busy 2-core machine).
        object_file: a model file (SDF/URDF/OBJ/...) that replaces the task's object
            (``sample_task_scenario``); the result's ``object_file`` names it (None: the task's own).
        refine_picks: refine the pick proposals on the demonstrations' scene patches
            (:mod:`manip_system.learning.refine`) when the pick checkpoint holds them: True or
            ``"ranked"``, ``"alternate"`` (refined and sampled candidates alternately; see
            :class:`~manip_system.learning.pose_model.PoseModel`) or False / ``"off"``; None: the
            task's :data:`DEFAULT_REFINE_PICKS` (the result's ``refine_picks`` says which ran).
        refine_places: the same for the place proposals, on the demonstrations' arrangements
            (:mod:`manip_system.learning.arrangements`); None: :data:`DEFAULT_REFINE_PLACES`.

    Raises:
        FileNotFoundError: a checkpoint or ``object_file`` is missing (the message names it).
        ValueError: ``object_file`` cannot be loaded as one free rigid body.
    """
    from manip_system.sim.tasks import check_object_file, sample_task_scenario

    if object_file is not None:  # fail before the checkpoints load
        object_file = check_object_file(object_file)
    import torch

    from manip_system.learning.pose_model import load_task_models

    torch.set_num_threads(threads)
    # The supervisor knows the table (floor_z) and rules out candidates below it itself, so the
    # proposers do not look for it in the scene cloud (the stack's figures were measured so).
    models = {stage: m.with_support(False) for stage, m in load_task_models(task, checkpoints).items()}
    models["pick"] = models["pick"].with_refinement(pick_refinement(task, refine_picks))
    models["place"] = models["place"].with_refinement(place_refinement(task, refine_places))
    t0 = time.perf_counter()
    stack = build_full_stack(
        sample_task_scenario(task, seed, split, object_file=object_file),
        pick_proposer=models["pick"], place_proposer=models["place"],
        meshcat=meshcat, num_candidates=num_candidates, seed=seed,
    )
    build_s = time.perf_counter() - t0
    if record and meshcat is not None:
        meshcat.StartRecording()
    try:
        out = run_episode(stack)
    finally:
        if record and meshcat is not None:
            from manip_system.viz.meshcat_draw import save_recording

            meshcat.StopRecording()
            meshcat.PublishRecording()
            save_recording(meshcat, record)
    out["timings"]["build"] = build_s
    out.update(seed=seed, split=split, checkpoints={k: m.info for k, m in models.items()},
               refine_picks=models["pick"].refine if models["pick"].patches is not None else "off",
               refine_places=models["place"].refine if models["place"].patches is not None else "off",
               object_file=None if object_file is None else str(object_file))
    return out
