"""RNGNet (Region-aware grasping in the Normalized Grasp Space): patches, network, training, detector.

``from dyngrasp.rngnet import RNGNetDetector`` gives the GraspDetector; the submodules hold the parts:
``anchors`` (theta bins, (gamma, beta) anchors), ``patches`` (centres and NGS patches), ``model``,
``targets`` (labels and losses), ``data`` / ``sampler`` / ``train`` (training), ``decode``, ``detector``.
"""

from .detector import CheckpointError, RNGNetDetector, default_checkpoint, load_checkpoint

__all__ = ["RNGNetDetector", "CheckpointError", "default_checkpoint", "load_checkpoint"]
