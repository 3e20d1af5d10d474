"""Site maps: a fused cloud plus the mapping run's keyframes (images, registered depth, poses) and their
cached appearance features (``format`` the folder, ``build`` the writer, ``load`` the reader)."""
