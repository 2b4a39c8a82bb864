"""Measurement models: pure functions (particles, observation, map) -> per-particle costs.

Every model returns a cost (lower is better) per particle; :mod:`localization.likelihood`
turns costs into log-likelihoods. ``MEASUREMENT_MODELS`` names them for the CLI.
"""
