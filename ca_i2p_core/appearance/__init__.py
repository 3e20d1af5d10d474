"""Pretrained appearance correspondences: XFeat features of the camera image matched against a site's
keyframes, whose features are lifted into the map through the keyframes' depth (``xfeat``, ``keyframes``)."""
