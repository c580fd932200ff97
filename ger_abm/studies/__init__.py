"""Runners of the paper's case studies: configuration in, results (data) out.

Figures are drawn by :mod:`viz` from these results; nothing here imports ``viz``.
"""
