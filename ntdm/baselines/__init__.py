"""Feed-forward baselines trained on the same data with the same backbone and budget as NTDM:
the paper's Res50-Pose (pose as classification over angle bins) and Res50-Class (category)."""
from ntdm.baselines.feedforward import AngleBins, FeedForward, evaluate_feedforward, load_feedforward, train_feedforward

__all__ = ["AngleBins", "FeedForward", "evaluate_feedforward", "load_feedforward", "train_feedforward"]
