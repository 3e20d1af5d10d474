"""Pretrained appearance correspondences: XFeat features of the camera image matched against a site's
keyframes, whose features are lifted into the map through the keyframes' depth (``xfeat``, ``keyframes``)."""

# Registrar.register(keyframes=..., sources=...) and the node's site_sources: which correspondences a site
# map registration solves with (docs/site_maps.md)
SITE_SOURCES = ("fallback", "both", "appearance")
