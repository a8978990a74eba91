"""The embedded synthetic driving world, in NAVSIM's shapes."""
