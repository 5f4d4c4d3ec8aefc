"""The PoseProposer system: ranked gripper poses from a pick and a place proposer, on request.

The supervisor puts a :class:`ProposalRequest` (stage, scene cloud O_s in W, grasp cloud O_e in G,
seed, a unique id) on its ``proposal_request`` output; this system's ``proposals`` output is the
:class:`ProposalResult` for it. The proposer runs only when that output is evaluated (the supervisor
does so once per request, in its periodic update) and the result is kept by request id, so one
request, i.e. one observation, costs one ``propose`` call and one scene encoding, however often
Drake evaluates the port.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, LeafSystem

from manip_system.core.types import PointCloud, PoseProposals

_REQUEST_IDS = itertools.count(1)


class Proposer(Protocol):
    """Anything that proposes ranked gripper poses (``manip_system.learning.pose_model.PoseModel``).
    One asked with a known floor (:attr:`ProposalRequest.floor_z`) also takes ``propose(...,
    floor_z=z)``, as ``PoseModel`` does."""

    def propose(self, scene: PointCloud, grasp: PointCloud, num_samples: int = 10,
                seed: int = 0) -> PoseProposals: ...


@dataclass(frozen=True)
class ProposalRequest:
    """What the supervisor asks the proposer for.

    Attributes:
        stage: "pick" or "place".
        scene: scene cloud O_s, frame "W".
        grasp: grasp cloud O_e, frame "G".
        seed: sampler seed.
        num_samples: K, the number of candidates wanted.
        uid: unique per request within a process (new requests get new ids automatically).
        floor_z: the table top's height in W, passed on as ``propose(..., floor_z=...)`` so that
            candidates through it rank last (:mod:`manip_system.core.floor`); None: not passed.
    """

    stage: str
    scene: PointCloud
    grasp: PointCloud
    seed: int = 0
    num_samples: int = 10
    uid: int = field(default_factory=lambda: next(_REQUEST_IDS))
    floor_z: float | None = None

    def __post_init__(self) -> None:
        if self.stage not in ("pick", "place"):
            raise ValueError(f"ProposalRequest.stage must be 'pick' or 'place', got {self.stage!r}")
        if self.num_samples < 1:
            raise ValueError(f"ProposalRequest.num_samples must be >= 1, got {self.num_samples}")
        if self.scene.frame != "W" or self.grasp.frame != "G":
            raise ValueError(f"ProposalRequest needs scene in 'W' and grasp in 'G', got "
                             f"{self.scene.frame!r}, {self.grasp.frame!r}")

    def __deepcopy__(self, memo):  # immutable: Drake copies abstract values often
        return self


@dataclass(frozen=True)
class ProposalResult:
    """The answer to one request.

    Attributes:
        request_uid: the request's ``uid`` (0: no request yet).
        proposals: ranked candidates, best first (None when the proposer failed or nothing was asked).
        seconds: wall time of the ``propose`` call.
        error: the proposer's error message, when it raised ``ValueError``.
    """

    request_uid: int = 0
    proposals: PoseProposals | None = None
    seconds: float = 0.0
    error: str = ""

    def __deepcopy__(self, memo):
        return self


class PoseProposer(LeafSystem):
    """Drake system around a pick and a place proposer.

    Input ports:
        ``proposal_request`` (abstract :class:`ProposalRequest` or None).
    Output ports:
        ``proposals`` (abstract :class:`ProposalResult`), computed on evaluation, cached by request id.

    Args:
        pick: the pick-stage proposer (e.g. ``PoseModel.load(".../TASK_pick.pt")``).
        place: the place-stage proposer.
    """

    def __init__(self, pick: Proposer, place: Proposer) -> None:
        super().__init__()
        for name, p in (("pick", pick), ("place", place)):
            if not callable(getattr(p, "propose", None)):
                raise ValueError(f"the {name} proposer must have a propose(scene, grasp, num_samples, seed) method")
        self.proposers = {"pick": pick, "place": place}
        self._request = self.DeclareAbstractInputPort("proposal_request", AbstractValue.Make(None))
        self.DeclareAbstractOutputPort("proposals", lambda: AbstractValue.Make(ProposalResult()), self._calc)
        self._cache: dict[int, ProposalResult] = {}
        #: Number of ``propose`` calls made (one per request).
        self.num_calls = 0

    def propose(self, request: ProposalRequest) -> ProposalResult:
        """Answer ``request`` (cached by ``request.uid``; the cache keeps the last 4 answers)."""
        if request.uid in self._cache:
            return self._cache[request.uid]
        t0 = time.perf_counter()
        self.num_calls += 1
        try:
            floor = {} if request.floor_z is None else {"floor_z": request.floor_z}
            out = self.proposers[request.stage].propose(request.scene, request.grasp, request.num_samples,
                                                        request.seed, **floor)
            if not isinstance(out, PoseProposals):
                raise ValueError(f"the {request.stage} proposer returned {type(out).__name__}, not PoseProposals")
            result = ProposalResult(request.uid, out, time.perf_counter() - t0)
        except ValueError as e:
            result = ProposalResult(request.uid, None, time.perf_counter() - t0, str(e))
        self._cache[request.uid] = result
        while len(self._cache) > 4:
            self._cache.pop(next(iter(self._cache)))
        return result

    def _calc(self, context: Context, output) -> None:
        request = self._request.Eval(context) if self._request.HasValue(context) else None
        output.set_value(ProposalResult() if request is None else self.propose(request))


def ranked(X_WG: np.ndarray, stage: str) -> PoseProposals:
    """Wrap ``X_WG [K, 4, 4]`` (already best first) as PoseProposals with scores K-1, ..., 0."""
    X_WG = np.asarray(X_WG, dtype=np.float64)
    return PoseProposals(X_WG, np.arange(len(X_WG), 0, -1, dtype=np.float64) - 1.0, stage)
