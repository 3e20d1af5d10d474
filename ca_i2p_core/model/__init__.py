"""The CA-I2P network: backbones, fusion transformer, CAA (ICE, PCE, CMCF) and losses. It knows nothing
of matching (``ca_i2p_core.matching``) and builds its non-learned inputs with ``ca_i2p_core.ops``."""

from ca_i2p_core.model.inputs import prepare_inputs
from ca_i2p_core.model.network import CAI2P

__all__ = ["CAI2P", "prepare_inputs"]
