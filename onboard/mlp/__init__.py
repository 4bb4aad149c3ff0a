"""The AI module of D²OC: MLP-MeanVar and MLP-AdaptiveStd behind numpy-in/numpy-out interfaces.

Importing this package does not import torch; torch is loaded when a model object is built.
"""
from .errors import FeatureError, MlpError, WeightsFileError
from .features import FEATURE_NAMES, K_NEIGHBOURS, N_FEATURES, sample_features
from .ai_estimator import AdaptiveStdConfig, AiEstimator, adaptive_target
from .weights import (FORMAT, FORMAT_VERSION, MeanVarWeights, default_kernel_weights_path,
                      default_weights_path, load_weights, save_weights)

__all__ = ["FeatureError", "MlpError", "WeightsFileError", "FEATURE_NAMES", "K_NEIGHBOURS",
           "N_FEATURES", "sample_features", "AdaptiveStdConfig", "AiEstimator", "adaptive_target",
           "FORMAT", "FORMAT_VERSION", "MeanVarWeights", "default_weights_path",
           "default_kernel_weights_path", "load_weights", "save_weights"]
