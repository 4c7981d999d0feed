"""The acting role: the simulated rig, its state estimator, controllers that run
in the loop (baseline, network policy) and the rig actor of the online pipeline."""
