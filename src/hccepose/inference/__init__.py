"""From an image, K and 2D boxes to poses (``estimator``), over a BOP split to files (``predict``) and over the
frames of a video (``tracker``); the Estimator's settings (``settings``), a prediction run's (``config``) and the
network-output cache (``cache``)."""

from hccepose.inference.cache import OutputCache
from hccepose.inference.config import PredictConfig
from hccepose.inference.estimator import Estimator, ObjectNetwork, PoseEstimate
from hccepose.inference.settings import InferenceSettings
from hccepose.inference.tracker import Tracker, TrackSettings

__all__ = ["Estimator", "InferenceSettings", "ObjectNetwork", "OutputCache", "PoseEstimate", "PredictConfig",
           "TrackSettings", "Tracker"]
