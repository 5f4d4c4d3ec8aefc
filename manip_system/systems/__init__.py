"""Drake LeafSystems that bridge the learned models and the simulator, and the full-stack diagram."""

from manip_system.systems.approach import candidate_directions, rank_approaches
from manip_system.systems.full_stack import (
    FullStack,
    build_full_stack,
    default_planner_config,
    run_episode,
)
from manip_system.systems.observer import Observation, ObservationRequest, Observer
from manip_system.systems.proposer import (
    PoseProposer,
    ProposalRequest,
    ProposalResult,
    Proposer,
    ranked,
)
from manip_system.systems.supervisor import (
    TIMING_KEYS,
    Outcome,
    Phase,
    Supervisor,
    SupervisorState,
)
from manip_system.systems.supervisor_config import SupervisorConfig

__all__ = [
    "FullStack", "Observation", "ObservationRequest", "Observer", "Outcome", "Phase", "PoseProposer",
    "ProposalRequest", "ProposalResult", "Proposer", "Supervisor", "SupervisorConfig", "SupervisorState",
    "TIMING_KEYS", "build_full_stack", "candidate_directions", "default_planner_config", "rank_approaches",
    "ranked", "run_episode",
]
