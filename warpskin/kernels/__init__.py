"""Warp code shared by every part: :mod:`~warpskin.kernels.common` (functions and
kernels: top-K, chunked sums, segments, the simplex QP, LBS playback) and
:mod:`~warpskin.kernels.launch` (CPU launches split over cores). Each part's
own kernels live beside its solver (``ssdr/kernels_*.py``, ...)."""
