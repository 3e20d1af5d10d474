"""The application layer: the ``ca-i2p`` command and what works on recordings with the whole localizer.

It sits above the library (``ca_i2p_core``), the message conversion (``msg_tools``) and the node
(``ca_i2p_ros``), and nothing imports it: ``cli`` (the entry point), ``bag_samples`` (a bag's messages
paired by stamp into the localizer's inputs), ``bag_frames`` (a recording's posed RGB-D frames for a site
map), ``replay_source`` and ``replay`` (``ca-i2p replay``: a bag through the localizer, scored),
``site_map`` (``ca-i2p map``) and ``bench`` (``ca-i2p bench``: one entry point for every benchmark).
"""
