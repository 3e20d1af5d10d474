"""The CA-I2P network: backbones, fusion transformer, CAA (ICE, PCE, CMCF), patches and losses.

``CAI2P`` and ``prepare_inputs`` are imported lazily: ``ca_i2p_core.matching`` uses model layers and
the network uses matching, so an eager import here would be circular.
"""

__all__ = ["CAI2P", "prepare_inputs"]


def __getattr__(name):
    if name == "CAI2P":
        from ca_i2p_core.model.network import CAI2P
        return CAI2P
    if name == "prepare_inputs":
        from ca_i2p_core.model.inputs import prepare_inputs
        return prepare_inputs
    raise AttributeError(f"module 'ca_i2p_core.model' has no attribute {name!r}")
