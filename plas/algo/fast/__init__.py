"""Fast implementations of PLAS's updates: the same signatures and results as `plas.algo.plas`, by hand."""
