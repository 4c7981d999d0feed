"""The acting role: the controllers that run in the loop (baseline, network
policy, mixture), episodes, labelled-state collection, the rig actor and the
held-out evaluator of the online pipeline, and the physical rig over ROS 2.
The simulated rig itself is :mod:`actors.sim`."""
