"""Post-training int8 quantization (pow2 and TFLite schemes) and the integer reference engine."""

from tinydrive.quant.engine import predict, run
from tinydrive.quant.model import QLayer, QuantModel
from tinydrive.quant.quantize import QuantConfig, quantize
from tinydrive.quant.store import (QuantRun, float_model_of, load_any_run, load_quant_run, load_quantized,
                                    pick_seed)

__all__ = ["QLayer", "QuantModel", "QuantConfig", "QuantRun", "float_model_of", "load_any_run", "load_quant_run",
           "load_quantized", "pick_seed", "quantize", "run", "predict"]
