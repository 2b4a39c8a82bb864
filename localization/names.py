"""Every named choice of a localisation run, once: the ``Literal`` types the configs use,
their tuples (the CLI's ``click.Choice`` lists) and per-method constants.

The registries that map these names to code (``resampling.RESAMPLERS``,
``likelihood.LIKELIHOODS``) are keyed by the same types, and a test holds them equal.
Light on purpose (no torch): ``mafs --help`` lists the choices without loading a model.
"""

from __future__ import annotations

from typing import Literal, get_args

Method = Literal["swa", "ncc", "hist", "mi", "orb"]
"""A measurement model: SWA-PF's semantic costs, or an RGB baseline."""
METHODS: tuple[Method, ...] = get_args(Method)
"""Every measurement model, in the order the tables list them."""
InitMethod = Literal["uniform", "layered", "semantic", "prior"]
INIT_METHODS: tuple[InitMethod, ...] = get_args(InitMethod)
AdaptiveScheme = Literal["shrink", "kld", "fixed"]
ADAPTIVE_SCHEMES: tuple[AdaptiveScheme, ...] = get_args(AdaptiveScheme)
LikelihoodName = Literal["exponential", "inverse_square"]
LIKELIHOOD_NAMES: tuple[LikelihoodName, ...] = get_args(LikelihoodName)
ResamplerName = Literal["systematic", "stratified", "multinomial", "residual"]
RESAMPLER_NAMES: tuple[ResamplerName, ...] = get_args(ResamplerName)
SemanticWeights = Literal["measured", "fixed"]
"""SWA's per-class weights: measured from the segmenter's confusion matrix, or hand-set."""
SEMANTIC_WEIGHTS: tuple[SemanticWeights, ...] = get_args(SemanticWeights)
LIKELIHOOD_SCALE: dict[Method, float] = {
    "swa": 0.25,
    "ncc": 0.02,
    "hist": 0.01,
    "mi": 0.02,
    "orb": 0.02,
}
"""Cost per e-fold of the exponential likelihood, per method (cost units differ): the value
``FilterConfig.likelihood.scale`` takes when it is left unset (None)."""
