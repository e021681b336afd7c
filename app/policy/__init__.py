"""Trained policies out of Drover: export to ONNX / TorchScript, run with onnxruntime, serve over HTTP."""
