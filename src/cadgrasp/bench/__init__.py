"""Benchmarks (``cadgrasp bench ...``). They print their configuration and device; tests never time anything."""
