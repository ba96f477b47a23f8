"""Deployment: the int8 model as generated C, .tflite and .onnx."""
