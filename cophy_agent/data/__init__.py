"""Feature and target builders, rasterisation, vocabulary, caching and datasets."""
