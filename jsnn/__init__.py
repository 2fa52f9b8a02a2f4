"""jsnn: spiking actor-critics for robust robot control, in JAX. See SPEC.md for equations E1...."""

from jsnn.encoders import EncoderParameters, encode_min_max, encode_poisson, encoder_currents, entropy_profile
from jsnn.networks import (
    LIFLayer,
    LILayer,
    MLPActor,
    MLPCritic,
    MLPNetworkConfig,
    SpikingActor,
    SpikingCritic,
    SpikingNetworkConfig,
    action_from_content,
    diagnostics_summary,
)
from jsnn.neurons import LIFParameters, LIParameters, li_scan, lif_scan, lif_step, li_step
from jsnn.surrogates import SURROGATES, arctan_spike, superspike, triangle_spike

__all__ = [
    "EncoderParameters", "LIFParameters", "LIParameters", "LIFLayer", "LILayer", "MLPActor", "MLPCritic",
    "MLPNetworkConfig", "SURROGATES", "SpikingActor", "SpikingCritic", "SpikingNetworkConfig",
    "action_from_content", "arctan_spike", "diagnostics_summary", "encode_min_max", "encode_poisson",
    "encoder_currents", "entropy_profile", "li_scan", "li_step", "lif_scan", "lif_step", "superspike",
    "triangle_spike",
]
