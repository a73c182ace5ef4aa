"""fedetr: keypoint detection and tracking from image frames fused with event streams."""

from fedetr.errors import FedetrError

__version__ = "0.1.0"
__all__ = ["FedetrError", "__version__"]


def load_model(path=None, *, fast=True, device="cpu"):
    """:func:`fedetr.nn.checkpoint.load_model`, imported on first use so that ``import fedetr`` stays torch-free."""
    from fedetr.nn.checkpoint import load_model as _load_model

    return _load_model(path, fast=fast, device=device)
