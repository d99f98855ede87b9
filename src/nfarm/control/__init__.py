"""The controllers: memberships, reactive steps, safety layers, compiled kernels, networks, policies, ONNX."""
