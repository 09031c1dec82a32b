"""``evaluate(reference, estimate, options) -> EvalResult``: association, alignment, APE, RPE, NEES, availability, jumps.

As in evo, the alignment chosen for the run applies to the estimate before both APE and RPE;
NEES uses the covariances carried into the aligned frame.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from vico.datasets.config import doc
from vico.datasets.errors import ConfigError
from vico.datasets.types import PoseEstimate, Trajectory

from .alignment import AlignMethod, align
from .association import AssociationRule, associate
from .availability import availability, jumps, outliers
from .choices import choice
from .consistency import nees
from .estimates import EstimateTable
from .metrics import (
    APE_RELATIONS,
    DeltaUnit,
    PoseRelation,
    ape_errors,
    delta_pairs,
    rpe_errors,
    statistics,
)
from .results import EvalResult

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["EvalOptions", "evaluate"]


@dataclass(frozen=True)
class EvalOptions:
    """How an estimate is compared with its reference (defaults as evo's ``evo_ape``/``evo_rpe``)."""

    association: AssociationRule = field(
        default=AssociationRule.NEAREST,
        metadata={"doc": "stamp association: nearest (evo), greedy (TUM tools), interpolate"},
    )
    t_max_diff_s: float = doc("largest stamp difference of a matched pair [s]", default=0.01)
    t_offset_s: float = doc("added to the estimate stamps for matching [s]", default=0.0)
    max_gap_s: float = doc("longest reference gap the interpolate rule bridges [s]", default=0.1)
    align: AlignMethod = field(
        default=AlignMethod.NONE,
        metadata={"doc": "alignment of the estimate: se3, sim3, origin, posyaw, none"},
    )
    n_align: int | None = doc("align on the first n matched poses (all when unset)", default=None)
    relations: tuple[PoseRelation, ...] = doc(
        "pose relations of APE and RPE", default=APE_RELATIONS
    )
    delta: float = doc("RPE delta between the poses of a pair", default=1.0)
    delta_unit: DeltaUnit = field(
        default=DeltaUnit.FRAMES,
        metadata={"doc": "unit of the RPE delta: f (frames), m, s, deg, rad"},
    )
    all_pairs: bool = doc("RPE over all pairs delta apart, not consecutive ones", default=False)
    rel_delta_tol: float = doc(
        "relative tolerance of the delta in all-pairs mode (m, s, deg, rad)", default=0.1
    )
    pairs_from_reference: bool = doc(
        "pick RPE pairs on the reference instead of the estimate", default=False
    )
    outlier_m: float = doc(
        "an epoch whose APE position error exceeds this is an outlier [m]", default=0.1
    )
    outlier_deg: float | None = doc(
        "... or whose APE rotation angle exceeds this [deg] (unset: not used)", default=None
    )
    nees_confidence: float = doc("confidence of the two-sided chi-square NEES bounds", default=0.95)
    hold_s: float | None = doc(
        "longest time an estimate covers after its stamp for availability [s] (unset: twice the median step)",
        default=None,
    )

    def __post_init__(self) -> None:
        rule = choice(AssociationRule, self.association, "association rule")
        object.__setattr__(self, "association", rule)
        object.__setattr__(self, "align", choice(AlignMethod, self.align, "alignment method"))
        unit = choice(DeltaUnit, self.delta_unit, "delta unit")
        object.__setattr__(self, "delta_unit", unit)
        relations = tuple(choice(PoseRelation, r, "pose relation") for r in self.relations)
        if not relations:
            msg = "at least one pose relation is needed"
            raise ConfigError(msg)
        object.__setattr__(self, "relations", tuple(dict.fromkeys(relations)))
        checks = {
            "t_max_diff_s": self.t_max_diff_s >= 0,
            "max_gap_s": self.max_gap_s >= 0,
            "delta": self.delta > 0,
            "rel_delta_tol": self.rel_delta_tol >= 0,
            "outlier_m": self.outlier_m >= 0,
            "nees_confidence": 0 < self.nees_confidence < 1,
        }
        for name, ok in checks.items():
            value = getattr(self, name)
            if not (ok and math.isfinite(value)):
                msg = f"{name} = {value} is out of range"
                raise ConfigError(msg)
        if not math.isfinite(self.t_offset_s):
            msg = f"t_offset_s = {self.t_offset_s} is not finite"
            raise ConfigError(msg)
        if self.n_align is not None and self.n_align < 1:
            msg = f"n_align = {self.n_align} must be at least 1"
            raise ConfigError(msg)
        if self.delta_unit is DeltaUnit.FRAMES and not float(self.delta).is_integer():
            msg = f"delta = {self.delta} must be a whole number of frames"
            raise ConfigError(msg)
        for name in ("outlier_deg", "hold_s"):
            value = getattr(self, name)
            if value is not None and not (value >= 0 and math.isfinite(value)):
                msg = f"{name} = {value} is out of range"
                raise ConfigError(msg)


def evaluate(
    reference: Trajectory,
    estimate: Iterable[PoseEstimate] | pd.DataFrame | Trajectory | EstimateTable,
    options: EvalOptions | None = None,
) -> EvalResult:
    """Score an estimate stream against the reference trajectory (both ``T_world_cam``).

    ``estimate`` is a sequence of :class:`PoseEstimate`, the estimates DataFrame, an
    :class:`EstimateTable` or a plain :class:`Trajectory` (all ``TRACKING``, no covariance).
    APE and RPE use the non-``LOST`` estimates that match a reference pose; availability uses
    every estimate's status over the reference's time span.
    """
    opts = options or EvalOptions()
    table = EstimateTable.coerce(estimate)
    usable = table.usable_indices()
    est_traj = Trajectory(
        table.stamps_ns[usable], table.positions[usable], table.quats_xyzw[usable]
    )
    assoc = associate(
        reference,
        est_traj,
        rule=opts.association,
        t_max_diff_s=opts.t_max_diff_s,
        t_offset_s=opts.t_offset_s,
        max_gap_s=opts.max_gap_s,
    )
    ref_m = assoc.reference
    alignment = align(ref_m, assoc.estimate, opts.align, opts.n_align)
    est_m = alignment.apply(assoc.estimate)
    rows = usable[assoc.est_index]

    epochs: dict[str, NDArray[Any]] = {
        "stamp_ns": est_m.stamps_ns.copy(),
        "ref_stamp_ns": ref_m.stamps_ns.copy(),
        "status": table.status[rows].astype(object),
        "x": est_m.positions[:, 0].copy(),
        "y": est_m.positions[:, 1].copy(),
        "z": est_m.positions[:, 2].copy(),
        "ref_x": ref_m.positions[:, 0].copy(),
        "ref_y": ref_m.positions[:, 1].copy(),
        "ref_z": ref_m.positions[:, 2].copy(),
    }

    ape_relations = [r for r in opts.relations if r in APE_RELATIONS]
    needed = list(dict.fromkeys([PoseRelation.TRANS_PART, PoseRelation.ANGLE_DEG, *ape_relations]))
    ape_all = ape_errors(ref_m, est_m, needed)
    trans_errors = ape_all[PoseRelation.TRANS_PART]
    angle_errors = ape_all[PoseRelation.ANGLE_DEG]
    ape_stats = {}
    for relation in ape_relations:
        ape_stats[relation] = statistics(ape_all[relation])
        epochs[f"ape_{relation.value}"] = ape_all[relation]

    rpe_stats = {}
    pair_frame: dict[str, NDArray[Any]] = {}
    n_pairs = 0
    if len(est_m) >= 2:
        source = ref_m if opts.pairs_from_reference else est_m
        i, j = delta_pairs(
            source,
            opts.delta,
            opts.delta_unit,
            all_pairs=opts.all_pairs,
            rel_delta_tol=opts.rel_delta_tol,
        )
        n_pairs = int(i.size)
        pair_frame = {
            "i": i,
            "j": j,
            "stamp_i_ns": est_m.stamps_ns[i],
            "stamp_j_ns": est_m.stamps_ns[j],
        }
        for relation, result in rpe_errors(ref_m, est_m, opts.relations, (i, j)).items():
            column = np.full(n_pairs, np.nan)
            column[result.kept] = (
                result.errors
            )  # the error ratio skips pairs without reference motion
            if result.errors.size:
                rpe_stats[relation] = statistics(result.errors)
            pair_frame[f"rpe_{relation.value}"] = column

    cov = np.asarray(table.covariance[rows])
    have_cov = np.isfinite(cov).all(axis=(1, 2))
    if have_cov.any():
        cov = cov.copy()
        cov[have_cov] = alignment.apply_covariance(cov[have_cov])
    nees_result = nees(ref_m, est_m, cov, opts.nees_confidence)
    for block in ("position", "orientation", "pose"):
        epochs[f"nees_{block}"] = (
            getattr(nees_result, block).values
            if nees_result is not None
            else np.full(len(est_m), np.nan)
        )

    avail = None
    if len(reference) >= 2:
        avail = availability(
            (int(reference.stamps_ns[0]), int(reference.stamps_ns[-1])),
            table.stamps_ns,
            table.status,
            t_offset_s=opts.t_offset_s,
            hold_s=opts.hold_s,
        )
    steps = jumps(ref_m, est_m) if len(est_m) >= 2 else None
    step_m = np.full(len(est_m), np.nan)
    step_deg = np.full(len(est_m), np.nan)
    if steps is not None:
        step_m[1:] = steps.step_m
        step_deg[1:] = steps.step_deg
    epochs["step_m"] = step_m
    epochs["step_deg"] = step_deg
    flags = outliers(trans_errors, opts.outlier_m, angle_errors, opts.outlier_deg)
    epochs["outlier"] = flags

    return EvalResult(
        options=opts,
        association=assoc,
        alignment=alignment,
        ape=ape_stats,
        rpe=rpe_stats,
        rpe_n_pairs=n_pairs,
        availability=avail,
        jumps=steps,
        outliers=int(flags.sum()),
        nees=nees_result,
        epoch_columns=epochs,
        rpe_pair_columns=pair_frame,
        reference_duplicate_stamps=reference.duplicate_stamps,
    )
