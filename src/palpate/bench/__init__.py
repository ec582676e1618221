"""Benchmarks of scale: ``palpate bench scale`` and ``palpate bench sweep``."""
