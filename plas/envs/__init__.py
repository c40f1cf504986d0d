"""Environments: the env registry (`registry`), the one observation flattening (`spaces`), the evaluator."""
