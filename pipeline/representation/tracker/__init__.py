"""CAD-model 6-DoF tracker (ICG-style: sparse viewpoint model, region + depth modalities, Gauss-Newton with
Tikhonov regularisation). ``model`` builds/caches the viewpoint models, ``modalities`` holds the two
modalities, ``tracker`` the per-part optimisation, quality and initialisation."""

from pipeline.representation.tracker.modalities import Frame
from pipeline.representation.tracker.model import ViewpointModel, load_model
from pipeline.representation.tracker.tracker import PartTracker, TrackerConfig, yaw_period

__all__ = ["Frame", "PartTracker", "TrackerConfig", "ViewpointModel", "load_model", "yaw_period"]
