"""Demonstration templates: what the scene looked like from each demonstrated pose, and an energy.

For every training demonstration d of a stage, a template keeps the first M grasp query points
``x_{d,i}`` of its grasp cloud (in G, farthest-point order, so the first M cover the cloud), their
grasp-field weights ``w_{d,i}`` and the body-frame scene descriptors the score model computes
there, ``ψ_{d,i} = D(R_dᵀ) ψ_d(X_d·x_{d,i})`` (:meth:`~manip_system.learning.score_model.
ScoreModel.scene_descriptors`), in the demonstration's own scene at its demonstrated pose X_d and
at the time :data:`TEMPLATE_TIME`. A candidate pose X in a new scene has the energy

    E(X) = min_d  Σ_i w̄_{d,i} |ψ(X·x_{d,i}) − ψ_{d,i}|² / s_d,    w̄ = w / Σ w,   s_d = mean_i |ψ_{d,i}|²,

small when the scene around X looks, from the gripper, like one of the demonstrations did: the
descriptor-matching energy of Descriptor Fields (NDF/EDF), evaluated with the score model's own
scene field. It is left-invariant like the model (the scene and X moved together give the same E).
:func:`~manip_system.learning.sampler.rank` adds a bonus for a small E to a sample's cluster density:
on held-out scenes the learned score leaves most samples in spurious modes (the gripper on the table,
the bottle's body instead of its cap), and there E is tens of times the value at valid poses.

A template also keeps, when the demonstrations recorded it (``meta["approach_W"][stage]``, see
:mod:`~manip_system.learning.dataset`), the direction of the demonstrated final motion onto the pose,
in G: ``a_d = R_dᵀ a_W``. The best-matching template d* of a candidate X carries it over as
``R_X a_{d*}`` (:func:`template_match`): the scene looks from X as demo d*'s did from X_d, so the
motion that worked there (a mug's handle threaded along the peg) points the same way here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch

from manip_system.learning.dataset import Demo

#: Diffusion time of the template descriptors (the FAST sampler's last time).
TEMPLATE_TIME = 0.01
#: Grasp query points per template (the first ones in farthest-point order).
TEMPLATE_POINTS = 12

_KEYS = ("points", "weights", "descriptors", "time")  # "approach_G" is optional


class DescriptorModel(Protocol):
    """What templates need from a score model (:class:`~manip_system.learning.score_model.ScoreModel`)."""

    dtype: torch.dtype
    device: torch.device

    def encode_scene(self, scene: object) -> object: ...

    def encode_grasp(self, grasp: object) -> object: ...

    def scene_descriptors(
        self, X: torch.Tensor, t: torch.Tensor | float, encoding: object, points: torch.Tensor
    ) -> torch.Tensor: ...

    def grasp_weights(self, grasp: object, t: torch.Tensor | float) -> torch.Tensor: ...


@dataclass(frozen=True)
class DemoTemplates:
    """Templates of D demonstrations (see the module docstring).

    Attributes:
        points: ``[D, M, 3]`` query points x_{d,i} in G [m].
        weights: ``[D, M]`` normalised grasp-field weights (each row sums to 1).
        descriptors: ``[D, M, C, 9]`` body-frame scene descriptors ψ_{d,i}.
        time: diffusion time the descriptors were evaluated at.
        approach_G: ``[D, 3]`` unit direction of each demonstration's final motion onto its pose,
            in G, or None when the demonstrations did not record it.
    """

    points: torch.Tensor
    weights: torch.Tensor
    descriptors: torch.Tensor
    time: float
    approach_G: torch.Tensor | None = None

    def __post_init__(self) -> None:
        D, M = self.weights.shape if self.weights.ndim == 2 else (-1, -1)
        if (
            D < 1
            or M < 1
            or tuple(self.points.shape) != (D, M, 3)
            or self.descriptors.ndim != 4
            or tuple(self.descriptors.shape[:2]) != (D, M)
            or self.descriptors.shape[3] != 9
        ):
            raise ValueError(
                "DemoTemplates need points [D, M, 3], weights [D, M] and descriptors [D, M, C, 9], "
                f"got {tuple(self.points.shape)}, {tuple(self.weights.shape)}, "
                f"{tuple(self.descriptors.shape)}"
            )
        if self.approach_G is not None and (
            tuple(self.approach_G.shape) != (D, 3)
            or not bool(torch.isfinite(self.approach_G).all())
            or not bool(((self.approach_G.norm(dim=1) - 1).abs() < 1e-6).all())
        ):
            raise ValueError(
                f"DemoTemplates.approach_G must hold {D} finite unit vectors [D, 3], "
                f"got shape {tuple(self.approach_G.shape)}"
            )
        if not 0 < float(self.time) <= 1:
            raise ValueError(f"DemoTemplates.time must be in (0, 1], got {self.time!r}")
        for name in ("points", "weights", "descriptors"):
            if not bool(torch.isfinite(getattr(self, name)).all()):
                raise ValueError(f"DemoTemplates.{name} contains NaN or infinite values")

    def __len__(self) -> int:
        return int(self.weights.shape[0])

    def state(self) -> dict[str, torch.Tensor]:
        """Plain tensors for a checkpoint (see :func:`from_state`)."""
        out = {
            "points": self.points.detach().cpu(),
            "weights": self.weights.detach().cpu(),
            "descriptors": self.descriptors.detach().cpu(),
            "time": torch.tensor(float(self.time), dtype=torch.float64),
        }
        if self.approach_G is not None:
            out["approach_G"] = self.approach_G.detach().cpu()
        return out

    @classmethod
    def from_state(cls, state: dict) -> DemoTemplates:
        """Rebuild from :meth:`state`; a ValueError names what is missing or malformed."""
        if not isinstance(state, dict) or any(k not in state for k in _KEYS):
            have = sorted(state) if isinstance(state, dict) else type(state).__name__
            raise ValueError(f"templates need the keys {list(_KEYS)}, got {have}")
        return cls(
            points=state["points"],
            weights=state["weights"],
            descriptors=state["descriptors"],
            time=float(state["time"]),
            approach_G=state.get("approach_G"),
        )


def demonstrated_approach(demo: Demo, stage: str) -> np.ndarray | None:
    """``[3]`` unit world direction of the demonstrated final motion of ``stage`` (from
    ``demo.meta["approach_W"]``), or None when the demonstration did not record one.

    Raises:
        ValueError: the recorded value is not a finite non-zero 3-vector.
    """
    rec = demo.meta.get("approach_W")
    if not isinstance(rec, dict) or rec.get(stage) is None:
        return None
    a = np.asarray(rec[stage], dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) < 1e-9:
        raise ValueError(f"meta['approach_W'][{stage!r}] must be a finite non-zero [3] vector, got {rec[stage]!r}")
    return a / np.linalg.norm(a)


@torch.no_grad()
def build_templates(
    model: DescriptorModel,
    demos: Sequence[Demo],
    stage: str,
    *,
    time: float = TEMPLATE_TIME,
    num_points: int = TEMPLATE_POINTS,
) -> DemoTemplates:
    """Templates of ``demos`` for one stage.

    Args:
        model: the trained score model.
        demos: the demonstrations it was trained on.
        stage: "pick" or "place".
        time: diffusion time of the descriptors.
        num_points: query points kept per demonstration (at most the model's grasp points).

    The templates carry ``approach_G`` when every demonstration recorded its approach
    (:func:`demonstrated_approach`), else None.
    """
    if not demos:
        raise ValueError("build_templates needs at least one demonstration")
    if isinstance(num_points, bool) or not isinstance(num_points, int) or num_points < 1:
        raise ValueError(f"num_points must be an integer >= 1, got {num_points!r}")
    encoded = []
    for demo in demos:
        s = demo.stage(stage)
        X = torch.as_tensor(s.X_WG, dtype=model.dtype, device=model.device)[None]
        encoded.append((model.encode_scene(s.scene), model.encode_grasp(s.grasp), X))
    M = min(num_points, *(len(genc) for _, genc, _ in encoded))  # tiny clouds have fewer points
    points, weights, descriptors = [], [], []
    for enc, genc, X in encoded:
        x = genc.points[:M]
        w = model.grasp_weights(genc, time)[0, :M]
        points.append(x)
        weights.append(w / w.sum())
        descriptors.append(model.scene_descriptors(X, time, enc, x)[0])
    approach = [demonstrated_approach(demo, stage) for demo in demos]
    approach_G = None
    if all(a is not None for a in approach):
        R = np.stack([demo.stage(stage).X_WG[:3, :3] for demo in demos])
        approach_G = torch.as_tensor(np.einsum("dji,dj->di", R, np.stack(approach)))
    return DemoTemplates(
        points=torch.stack(points).cpu(),
        weights=torch.stack(weights).cpu(),
        descriptors=torch.stack(descriptors).cpu(),
        time=float(time),
        approach_G=approach_G,
    )


def template_energy(
    model: DescriptorModel, encoding: object, X: torch.Tensor, templates: DemoTemplates
) -> torch.Tensor:
    """``[P]`` float64 energy E of poses ``X [P, 4, 4]`` (X_WG) in the scene of ``encoding``."""
    return template_match(model, encoding, X, templates)[0]


def transferred_approach(X: torch.Tensor, templates: DemoTemplates, index: torch.Tensor) -> torch.Tensor | None:
    """``[P, 3]`` float64 world approach directions ``R_X a_d`` for poses ``X [P, 4, 4]`` matched to
    templates ``index [P]`` (:func:`template_match`), or None without ``approach_G``."""
    if templates.approach_G is None:
        return None
    a = templates.approach_G.to(torch.float64)[index.long()]
    return torch.einsum("pij,pj->pi", X[:, :3, :3].to(torch.float64).cpu(), a)


@torch.no_grad()
def template_match(
    model: DescriptorModel, encoding: object, X: torch.Tensor, templates: DemoTemplates
) -> tuple[torch.Tensor, torch.Tensor]:
    """Energy E ``[P]`` (float64) of poses ``X [P, 4, 4]`` (X_WG) in the scene of ``encoding`` and
    the index ``[P]`` of the best-matching template of each.

    One descriptor evaluation of the P poses at the query points of all D templates together
    (P × D × M field queries).
    """
    dev, dt = model.device, model.dtype
    D, M = templates.weights.shape
    t = torch.full((X.shape[0],), templates.time, dtype=dt, device=dev)
    points = templates.points.reshape(D * M, 3).to(dev, dt)
    psi = model.scene_descriptors(X.to(dev, dt), t, encoding, points).to(torch.float64)
    ref = templates.descriptors.to(dev, torch.float64)  # [D, M, C, 9]
    psi = psi.reshape(X.shape[0], D, M, *ref.shape[2:])
    diff = ((psi - ref[None]) ** 2).sum((-1, -2))  # [P, D, M]
    scale = (ref**2).sum((-1, -2)).mean(-1).clamp_min(1e-30)  # [D]
    e = (diff * templates.weights.to(dev, torch.float64)[None]).sum(-1) / scale  # [P, D]
    best, index = e.min(1)
    return best.cpu(), index.cpu()
