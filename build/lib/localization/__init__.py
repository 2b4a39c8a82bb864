"""localization: SWA-PF, the semantic-weighted adaptive particle filter, and its baselines."""
