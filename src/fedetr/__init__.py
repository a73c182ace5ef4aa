"""fedetr: keypoint detection and tracking from image frames fused with event streams."""

import os

# Two OpenMP pools share the CPU in one process: torch's and numba's (the event simulator). With
# the default busy-waiting, idle threads of one pool spin on the cores the other needs: measured on
# the 2-core development VM, a training step took 18.9 s instead of 1.7 s and a network forward
# 4.3 s instead of 2.7 s. Passive waiting avoids that; it must be set before the OpenMP runtime
# starts, i.e. before torch is imported. A value the user has set is kept.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from fedetr.errors import FedetrError  # noqa: E402

__version__ = "0.1.0"
__all__ = ["FedetrError", "__version__", "load_model"]


def load_model(path=None, *, fast=True, device="cpu"):
    """:func:`fedetr.nn.checkpoint.load_model`, imported on first use so that ``import fedetr`` stays torch-free."""
    from fedetr.nn.checkpoint import load_model as _load_model

    return _load_model(path, fast=fast, device=device)
