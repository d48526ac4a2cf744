"""Exported policies: the policy's control step (:mod:`s2s.core.policy.step`) written to ONNX or TorchScript,
loaded back by their own runtimes, and checked against the bundle."""
