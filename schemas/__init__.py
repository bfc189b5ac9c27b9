"""Dataset schemas (JSON), shipped inside the package as ``peduncle.schemas``."""
