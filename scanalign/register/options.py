"""Hyperparameters of registration (pairwise and joint), all relative to the object's size.

Every length here is a fraction of the object size (the bounding-box diagonal of the
views' points, see `cloud.object_size`), so one setting fits a 5 cm figurine and a
2 m statue alike. No absolute metres anywhere.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class IcpStage:
    """One level of coarse-to-fine ICP.

    distance: maximum correspondence distance, fraction of the object size;
    voxel: voxel size of the clouds at this level, fraction of the object size;
    iterations: at most this many ICP iterations.
    """

    distance: float
    voxel: float
    iterations: int


@dataclass(frozen=True)
class IcpOptions:
    """Coarse-to-fine point-to-plane ICP (2 %, 1 %, 0.5 % of the size by default).

    Most iterations go to the coarse level, which is cheap and does the moving; the
    finer levels only polish (at 640x480 this is about 3 times faster than 30 each).
    spacing_factor: a level's correspondence distance is never below this many median
    point spacings, so sparse scans (low resolution) still find their neighbours.
    """

    stages: tuple[IcpStage, ...] = (
        IcpStage(distance=0.02, voxel=0.01, iterations=50),
        IcpStage(distance=0.01, voxel=0.005, iterations=20),
        IcpStage(distance=0.005, voxel=0.0035, iterations=10),
    )
    spacing_factor: float = 2.0


@dataclass(frozen=True)
class GlobalOptions:
    """FPFH features (Open3D) + RANSAC (numpy, seeded: deterministic).

    voxel: fraction of the object size the clouds are downsampled to;
    feature_radius, distance: in voxels (FPFH radius, RANSAC inlier distance);
    edge_length: the edge-length checker's similarity (0..1);
    max_iterations: triplets drawn at most; confidence: stop once an all-inlier triplet
    has been drawn with this probability, given the best inlier ratio so far.
    """

    voxel: float = 0.02
    feature_radius: float = 5.0
    feature_max_nn: int = 100
    distance: float = 1.5
    edge_length: float = 0.9
    max_iterations: int = 100_000
    confidence: float = 0.999
    seed: int = 0


@dataclass(frozen=True)
class VerdictOptions:
    """When a refined pose is believed.

    min_fitness: fraction of source points with a target point within the final ICP
    distance; max_rmse_ratio: inlier RMSE over the final ICP distance (a wrong
    alignment gives about 0.5-0.65, a right one 0.25-0.45); max_violation: the
    fraction of points one view puts where the other saw free space (in front of its
    surface, or outside its silhouette unless its camera sees it edge-on, see
    `verdict.SILHOUETTE_INCIDENCE_DEG`): right poses stay near 0.1,
    wrong ones with a good fitness reach 0.2-0.8 (1.0 switches the check off, for scans
    whose background is not empty); max_correction_deg and max_correction_shift
    (fraction of the size): how far ICP may move an informative start pose before the
    two are said to disagree.
    agreement_deg and agreement_shift (fraction of the size): how close the refined
    poses of two independent starts (the network's and FPFH + RANSAC's) must come to
    count as one pose (`pair.agreed_hypothesis`).
    """

    min_fitness: float = 0.2
    max_rmse_ratio: float = 0.5
    max_violation: float = 0.15
    max_correction_deg: float = 10.0
    max_correction_shift: float = 0.1
    agreement_deg: float = 1.0
    agreement_shift: float = 0.01


@dataclass(frozen=True)
class JointOptions:
    """Joint refinement of the aligned views (`joint.refine_jointly`).

    rounds: passes over the views at most; converged_deg and converged_shift (fraction
    of the size): a pass that moves no view further is the last.
    distance: ICP's correspondence distance, a fraction of the size (the finest pairwise
    ICP level's: this stage polishes, it does not search); spacing_factor: the distance
    is never below this many point spacings.
    voxel: the clouds' voxel size, a fraction of the size (below a pixel's spacing at
    160x128, which keeps every point; at 640x480 it keeps about 15 000 of a view's
    points, and the stage took a third of its time at half this voxel);
    iterations: ICP iterations per view and pass.
    neighbour_angle_deg: a view is fitted to the views whose optical axes lie within
    this angle of its own; those further round see the object's other side, whose
    points would pull it wherever a part is thinner than the distance.
    max_correction_deg and max_correction_shift (fraction of the size): a view that a
    pass would move further from its given pose keeps that pose, since a polish that
    moves that far has slid to another fit rather than tightened this one.
    """

    rounds: int = 3
    converged_deg: float = 0.01
    converged_shift: float = 0.0001
    distance: float = 0.005
    # Half a spacing, not pairwise ICP's two: from a close start a point's partner is
    # that near, and a wider reach let far points pull views off on the benchmark
    # (4 x 90 degrees at 160x128: 0.17 -> 1.18 degrees on one sequence, 0.17 -> 0.15 at 0.5).
    spacing_factor: float = 0.5
    voxel: float = 0.007
    iterations: int = 30
    neighbour_angle_deg: float = 100.0
    max_correction_deg: float = 2.0
    max_correction_shift: float = 0.02


@dataclass(frozen=True)
class RegisterOptions:
    """Everything `register_pair` needs; `fallback` runs FPFH + RANSAC on a failed pair."""

    icp: IcpOptions = field(default_factory=IcpOptions)
    global_: GlobalOptions = field(default_factory=GlobalOptions)
    verdict: VerdictOptions = field(default_factory=VerdictOptions)
    fallback: bool = True
