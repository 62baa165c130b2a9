"""Batches of simulated throws: one process (`batch.run_local`) or Ray workers (`on_ray.run_on_ray`), the same
results either way (`batch`: each throw is a function of its spec alone)."""
