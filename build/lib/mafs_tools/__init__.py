"""mafs_tools: the dataset toolkit and shared core of mafs (geo types, dataset layout, CLI)."""

__version__ = "0.1.0"
