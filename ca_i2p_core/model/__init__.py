"""The CA-I2P network: backbones, fusion transformer, CAA (ICE, PCE, CMCF), patches and losses."""
from ca_i2p_core.model.inputs import prepare_inputs
from ca_i2p_core.model.network import CAI2P

__all__ = ["CAI2P", "prepare_inputs"]
