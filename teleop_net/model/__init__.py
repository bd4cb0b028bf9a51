"""Python-side model: robots, controllers, profiles, netem, metrics and the experiment
description, over the jitted kernels in :mod:`teleop_net.kernels`."""
