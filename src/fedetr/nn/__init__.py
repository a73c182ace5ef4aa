"""The FE-DeTr network (:class:`FeDeTr`), its fast deformable convolution and checkpoint I/O."""

from fedetr.nn.model import FeDeTr, FeDeTrConfig

__all__ = ["FeDeTr", "FeDeTrConfig"]
