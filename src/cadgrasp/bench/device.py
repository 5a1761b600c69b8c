"""Where benchmarks get the description of their machine (:mod:`cadgrasp.machine`)."""

from cadgrasp.machine import device_info

__all__ = ["device_info"]
