"""The per-Gaussian feature row both compositors read (the XLA loop, ``composite``, and the Pallas kernels).

``rasterize.prepare_tiles`` gathers one row of ``NUM_FEATURES`` float32 values per (tile, Gaussian)
hit, in this order: the projected centre (px), the conic (inverse 2D covariance a, b, c:
``sigma = (a dx^2 + 2 b dx dy + c dy^2) / 2``), the opacity, the colour (r, g, b) and the camera depth (m).
"""

MEAN_X, MEAN_Y = 0, 1
CONIC_A, CONIC_B, CONIC_C = 2, 3, 4
OPACITY = 5
COLOR = slice(6, 9)
RED, GREEN, BLUE = range(COLOR.start, COLOR.stop)
DEPTH = 9
NUM_FEATURES = DEPTH + 1
