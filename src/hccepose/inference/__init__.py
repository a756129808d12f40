"""From an image, K and 2D boxes to poses (``estimator``), and over a BOP split to files (``predict``)."""

from hccepose.inference.estimator import Estimator, ObjectNetwork, PoseEstimate

__all__ = ["Estimator", "ObjectNetwork", "PoseEstimate"]
