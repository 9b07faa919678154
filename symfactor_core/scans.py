"""Deprecated: the raw-scan generators moved to :mod:`symfactor_core.synthetic` (kept until the tests and benches of other slices import them from there)."""

from .synthetic import RawScan, generate_raw_scans, make_raw_scan, random_rotation

__all__ = ["RawScan", "make_raw_scan", "generate_raw_scans", "random_rotation"]
