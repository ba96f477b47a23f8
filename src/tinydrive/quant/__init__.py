"""Post-training int8 quantization (pow2 and TFLite schemes) and the integer reference engine."""

from tinydrive.quant.engine import predict, run
from tinydrive.quant.model import QLayer, QuantModel
from tinydrive.quant.quantize import QuantConfig, quantize

__all__ = ["QLayer", "QuantModel", "QuantConfig", "quantize", "run", "predict"]
