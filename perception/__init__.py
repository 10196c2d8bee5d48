"""Perception: RGB-D frame + text prompt -> target and non-target masks and clouds.

Pure computation over numpy arrays and small typed values; the ONNX model adapters load
their weight files when constructed and do nothing else outside memory.
"""
