"""The network: INV-Net flow, pose heads, Procrustes, losses and weights files."""

from scanalign.net.config import InvNetConfig, PoseNetConfig
from scanalign.net.flow2pose import Flow2PoseNet, Flow2PoseOutput
from scanalign.net.invnet import InvNet, InvNetOutput
from scanalign.net.losses import LossTarget, LossTerms, LossWeights, flow2pose_loss
from scanalign.net.pose import Pose
from scanalign.net.weights import load_weights, read_metadata, save_weights

__all__ = [
    "Flow2PoseNet", "Flow2PoseOutput", "InvNet", "InvNetConfig", "InvNetOutput", "LossTarget",
    "LossTerms", "LossWeights", "Pose", "PoseNetConfig", "flow2pose_loss", "load_weights",
    "read_metadata", "save_weights",
]
