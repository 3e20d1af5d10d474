"""CA-I2P image-to-point-cloud registration. Pure Python + torch; never imports ROS.

Pipeline, one sub-package a stage: data -> model -> matching -> pose -> metrics.
"""

__version__ = "0.1.0"
