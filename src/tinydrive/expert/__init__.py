"""The expert: the handcrafted line-scan classifier (CVA) and its camera's auto-exposure."""

from tinydrive.expert.cva import CVA, CVAConfig
from tinydrive.expert.exposure import AutoExposure, ExposureConfig

__all__ = ["CVA", "CVAConfig", "AutoExposure", "ExposureConfig"]
