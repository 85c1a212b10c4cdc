"""The entry point: a humanoid (or isolated spine) with one of the spine models.

>>> model = build_model("coupled24")           # doctest: +SKIP
>>> model.counts()["free"]                     # doctest: +SKIP
9

Run ``python -m solver.body.models`` to print the counts of every model.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from ..constraints import LinearEquality, LinearInequality
from ..skeleton import Skeleton
from .hanim import SPINE_REGIONS, build_humanoid
from .spine import SPINES, build_spine, coupling_counts

__all__ = ["BODIES", "SPINES", "Model", "build_model"]

BODIES = ("full", "spine")


@dataclass(frozen=True)
class Model:
    """A skeleton with its spine coupling, ready for the solver and the Blender add-on.

    ``regions`` maps "lumbar", "thoracic", "cervical", "head", "arms", "legs", "root" to bone
    names; ``bone_lengths`` is each bone's display length (tail = head + length along local Y);
    ``sites`` maps effector names (``l_heel``, ``l_toe``, ``l_hand``, ``r_...``, ``head``,
    ``eyes``) to a joint and a point in its frame.
    """

    name: str
    spine: str
    body: str
    skeleton: Skeleton
    equalities: tuple[LinearEquality, ...]
    inequalities: tuple[LinearInequality, ...]
    regions: dict[str, tuple[str, ...]]
    bone_lengths: dict[str, float]
    sites: dict[str, tuple[str, tuple[float, float, float]]]
    height: float

    def counts(self) -> dict[str, int]:
        """Spine dofs (vertebrae only), equalities, inequalities, free dofs (dofs minus the
        rank of the equalities) and the dofs of the same vertebrae uncoupled (3 each)."""
        bones = {b for r in SPINE_REGIONS for b in self.regions[r]}
        sk = self.skeleton
        dofs = [
            d
            for d, j in zip(sk.dof_names, sk.dof_joint, strict=True)
            if sk.joints[j].bone_name in bones
        ]
        return coupling_counts(dofs, self.equalities, self.inequalities, len(bones))


def build_model(
    spine: str = "coupled24",
    body: str = "full",
    height: float = 1.75,
    mass: float = 75.0,
    cross_coupling: bool = False,
    *,
    data: Mapping[str, Any] | None = None,
    limits: Mapping[str, Any] | None = None,
) -> Model:
    """Build ``spine`` (one of :data:`SPINES`) in a ``body`` ("full" humanoid or the isolated
    "spine") of standing ``height`` (m) and total ``mass`` (kg).

    ``cross_coupling`` adds the cervical torsion / lateral bending coupling (coupled spines).
    ``data`` replaces ``data/spine_ranges.toml`` (e.g. a loaded copy with a changed range),
    ``limits`` replaces ``data/body_limits.toml`` (the limb limits).

    Returns:
        The :class:`Model`: the skeleton with its coupling constraints, regions and sites.
    """
    if spine not in SPINES:
        raise ValueError(f"spine must be one of {', '.join(SPINES)}; got {spine!r}")
    if body not in BODIES:
        raise ValueError(f"body must be one of {', '.join(BODIES)}; got {body!r}")
    for arg, value in (("height", height), ("mass", mass)):
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        if not ok or not math.isfinite(value) or value <= 0:
            raise ValueError(f"{arg} must be a finite number > 0 (metres/kg); got {value!r}")
    spine_model = build_spine(spine, data=data, cross_coupling=cross_coupling)
    humanoid = build_humanoid(spine_model.motions, body, height, mass, data=data, limits=limits)
    return Model(
        name=f"{spine}/{body}",
        spine=spine,
        body=body,
        skeleton=humanoid.skeleton,
        equalities=spine_model.equalities,
        inequalities=spine_model.inequalities,
        regions=humanoid.regions,
        bone_lengths=humanoid.bone_lengths,
        sites=humanoid.sites,
        height=humanoid.height,
    )


def main() -> None:
    """Print the counts of every model."""
    keys = ("dofs", "equalities", "inequalities", "free", "uncoupled")
    print(f"{'spine':<12}" + "".join(f"{k:>13}" for k in keys))
    for name in SPINES:
        counts = build_model(name, body="spine").counts()
        print(f"{name:<12}" + "".join(f"{counts[k]:>13}" for k in keys))


if __name__ == "__main__":
    main()
