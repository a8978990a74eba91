"""CoPhy's modules: encoder, cognition (BE, scorer), trajectory encoder + refiner, world model,
spatial decoder, physical score head, hierarchical selection, and the composed model."""
