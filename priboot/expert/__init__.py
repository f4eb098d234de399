"""The behaviour-cloning expert: samples from logs, the network, its controllers, runtimes, training."""

# Here rather than in runtime.py so the CLI can name them without importing torch.
RUNTIMES = ("onnxruntime", "openvino-int8", "torch")  # where the network runs: priboot/expert/runtime.py
DEFAULT_RUNTIME = "onnxruntime"
