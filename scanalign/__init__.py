"""scanalign: align turntable sequences of partial RGB-D scans (INV-Flow2PoseNet)."""

__version__ = "0.1.0"
