"""Training with pytorch-lightning: the module NAVSIM uses (same contract), callbacks, the standalone loop."""
