"""vico.replay: the replay pipeline, the benchmark runner and the vico command line."""
