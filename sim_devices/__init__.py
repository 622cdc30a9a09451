"""The simulated rig: the true robot (nominal plus seeded errors), sensor models, synthetic
campaigns. Nothing outside this package knows the true parameters, except through `/sim/truth`."""

from sim_devices.synth import SynthCampaign, synthesize
from sim_devices.truth import ErrorModel, true_geometry

__all__ = ["ErrorModel", "SynthCampaign", "synthesize", "true_geometry"]
