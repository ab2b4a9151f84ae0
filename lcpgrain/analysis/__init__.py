"""Statistics on the results of many runs (size effect, Weibull fits)."""
from lcpgrain.analysis.weibull import (SizeEffectFit, WeibullError, WeibullFit, median_ranks, size_effect_fit,
                                       weibull_fit)

__all__ = ["SizeEffectFit", "WeibullError", "WeibullFit", "median_ranks", "size_effect_fit", "weibull_fit"]
