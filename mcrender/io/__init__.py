"""Image input/output: EXR (float32 RGB + metadata), PNG previews, reading references."""
from .exr import read_exr, read_exr_layers, write_exr  # noqa: F401
from .png import read_image, tonemap, write_png  # noqa: F401
