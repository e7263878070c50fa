"""Registration: ICP refinement of pose hypotheses, FPFH + RANSAC fallback and the
verdict of each pair, and the joint refinement of all aligned views. The only package
that knows Open3D registration."""

from scanalign.register.cloud import ScanCloud, object_size, sequence_size
from scanalign.register.global_registration import fpfh_ransac
from scanalign.register.icp import IcpResult, refine_icp
from scanalign.register.joint import JointResult, refine_jointly
from scanalign.register.options import (
    GlobalOptions,
    IcpOptions,
    IcpStage,
    JointOptions,
    RegisterOptions,
    VerdictOptions,
)
from scanalign.register.pair import (
    AGREED_METHOD,
    GLOBAL_METHOD,
    Candidate,
    FirstLine,
    PairResult,
    PoseHypothesis,
    agreed_hypothesis,
    finish_pair,
    identity_hypothesis,
    reconsider,
    register_first_line,
    register_pair,
)
from scanalign.register.threads import PAIR_WORKERS, deterministic_open3d, map_in_threads
from scanalign.register.verdict import Verdict, judge, visibility_violation

__all__ = [
    "AGREED_METHOD", "GLOBAL_METHOD", "PAIR_WORKERS", "Candidate", "FirstLine", "GlobalOptions", "IcpOptions",
    "IcpResult", "IcpStage",
    "JointOptions", "JointResult", "PairResult", "PoseHypothesis", "RegisterOptions", "ScanCloud",
    "Verdict", "VerdictOptions", "agreed_hypothesis", "deterministic_open3d", "finish_pair", "fpfh_ransac",
    "identity_hypothesis", "judge", "map_in_threads",
    "object_size", "sequence_size", "reconsider", "refine_icp", "refine_jointly",
    "register_first_line", "register_pair", "visibility_violation",
]
