"""Measurement models: pure functions (particles, observation, map) -> per-particle costs.

Every model returns a cost (lower is better) per particle; :mod:`localization.likelihood`
turns costs into log-likelihoods. ``swa``: SWA-PF's semantic cost; ``intensity`` (NCC,
histogram, mutual information) and ``features`` (ORB): the RGB baselines, bound to a
route's frames by ``baselines``; ``projection``: where sample points fall on the map (the
baselines'); ``dense``: the slow, exact dense SWA formulation that checks ``swa``. The
methods' names are :data:`localization.names.METHODS`; a frame's model reaches the filter
as a :class:`localization.state.Measurement`.
"""
