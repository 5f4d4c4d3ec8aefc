"""The Observer system: scene and grasp-cloud observations on request, from the station's cameras.

It is the station's :class:`~manip_system.sim.perception.ScenePerception` (same cameras, labels and
cleaning) with one more input, ``observation_request`` (an :class:`ObservationRequest` from the
supervisor), and one more output, ``observation``: the scene cloud in W, and when the request holds a
:class:`~manip_system.sim.perception.GraspCrop`, also the grasp cloud O_e in G and the scene without
the crop (the held object). The cameras render only when ``observation`` is evaluated, and each
request is answered once (cached by id).
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context

from manip_system.core.types import PointCloud
from manip_system.sim.perception import GraspCrop, ScenePerception
from manip_system.sim.station import Station, robot_render_labels

_REQUEST_IDS = itertools.count(1)


@dataclass(frozen=True)
class ObservationRequest:
    """Observe the scene; with ``crop``, also the gripper and what it holds.

    Attributes:
        crop: box in G around the gripper at its (measured) pose, or None for a plain scene observation.
        uid: unique per request.
    """

    crop: GraspCrop | None = None
    uid: int = field(default_factory=lambda: next(_REQUEST_IDS))

    def __deepcopy__(self, memo):
        return self


@dataclass(frozen=True)
class Observation:
    """One observation.

    Attributes:
        request_uid: the request's id (0: nothing asked yet).
        scene: scene cloud O_s in W (without the crop's points when a crop was given).
        grasp: grasp cloud O_e in G (empty without a crop).
        seconds: wall time of rendering and cleaning.
    """

    request_uid: int = 0
    scene: PointCloud = field(default_factory=lambda: PointCloud.empty("W"))
    grasp: PointCloud = field(default_factory=lambda: PointCloud.empty("G"))
    seconds: float = 0.0

    def __deepcopy__(self, memo):
        return self


class Observer(ScenePerception):
    """ScenePerception plus on-request observations (see the module docstring).

    Input ports: the camera image ports of :class:`ScenePerception`, and ``observation_request``.
    Output ports: those of :class:`ScenePerception`, and ``observation`` (abstract :class:`Observation`).
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._obs_request = self.DeclareAbstractInputPort("observation_request", AbstractValue.Make(None))
        self.DeclareAbstractOutputPort("observation", lambda: AbstractValue.Make(Observation()), self._calc_obs)
        self._cache: dict[int, Observation] = {}

    @classmethod
    def for_station(cls, station: Station) -> Observer:
        """An observer with ``station``'s cameras, robot labels and perception settings."""
        if not station.cameras:
            raise ValueError("the station has no cameras (build it with cameras=True and camera specs)")
        robot = station.robot
        labels = robot_render_labels(station.plant, station.scene_graph, [robot.iiwa, robot.wsg])
        gripper = robot_render_labels(station.plant, station.scene_graph, [robot.wsg])
        return cls(station.cameras, labels, station.scenario.perception, gripper_labels=gripper)

    def observe(self, context: Context, request: ObservationRequest) -> Observation:
        """Answer ``request`` with this system's ``context`` (cached by ``request.uid``)."""
        if request.uid in self._cache:
            return self._cache[request.uid]
        t0 = time.perf_counter()
        if request.crop is None:
            obs = Observation(request.uid, self.scene_cloud(context), PointCloud.empty("G"))
        else:
            scene = self.scene_cloud(context, exclude=request.crop)
            obs = Observation(request.uid, scene, self.grasp_cloud(context, request.crop))
        obs = Observation(obs.request_uid, obs.scene, obs.grasp, time.perf_counter() - t0)
        self._cache = {request.uid: obs}
        return obs

    def _calc_obs(self, context: Context, output) -> None:
        req = self._obs_request.Eval(context) if self._obs_request.HasValue(context) else None
        output.set_value(Observation() if req is None else self.observe(context, req))
