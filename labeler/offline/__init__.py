"""The offline pipeline: one expert run widened into a tube of states
(:mod:`.augment`), states sampled near the path for benchmarks (:mod:`.sampling`),
and a states file labelled in resumable chunks over the pool (:mod:`.labeling`)."""
