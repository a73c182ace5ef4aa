"""fedetr: keypoint detection and tracking from image frames fused with event streams."""

from fedetr.errors import FedetrError

__version__ = "0.1.0"
__all__ = ["FedetrError", "__version__"]
