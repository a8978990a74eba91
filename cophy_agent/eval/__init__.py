"""Evaluation on the synthetic world: open-loop metrics (L2, collisions, off-road) from ground-truth geometry."""
