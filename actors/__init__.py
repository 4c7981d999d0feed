"""The acting role: the simulated rig, its state estimator, the controllers that
run in the loop (baseline, network policy), episodes, labelled-state collection,
and the rig actor and evaluator of the online pipeline."""
