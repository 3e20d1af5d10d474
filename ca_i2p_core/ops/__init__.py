"""Operations below the model and the matcher: the KPConv point pyramid and kernel geometry, image and
point patches with their overlaps, feature-map sampling, image normalisation. Pure functions of arrays and
tensors; nothing here imports another ca_i2p_core package except ``geometry``."""
