"""Evaluation: OpenCOOD-identical AP (``ap``), protocol tables, latency."""
