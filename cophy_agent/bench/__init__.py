"""Experiments on the synthetic world: the paper's ablation table (``cophy bench ablation``)."""
