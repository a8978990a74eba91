"""Stage 3: rewards from imagined BEV maps and the GRPO trainer of the refiner."""
