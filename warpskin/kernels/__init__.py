"""Warp kernels and their launchers, nothing else.

Kernels see arrays and scalars only; they know nothing of USD or files.
Per-vertex data lives on the device in float32 (frames) or float64 (rest,
weights); every sum over many vertices or frames is accumulated in float64.
"""
