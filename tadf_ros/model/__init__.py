"""The TADF model (EndoSurf-style fields + NeuS rendering + losses) and its trainer."""

from tadf_ros.model.config import TADFConfig, endosurf_config
from tadf_ros.model.trainer import Trainer

__all__ = ['TADFConfig', 'Trainer', 'endosurf_config']
