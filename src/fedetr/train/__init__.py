"""Self-supervised training of FE-DeTr (spec/training.md), importable piece by piece.

* :mod:`~fedetr.train.warp` — differentiable perspective warp (``warp_perspective``, ``relative_homographies``).
* :mod:`~fedetr.train.losses` — consistency, peaky and consistency-peaky losses (``fedetr_loss``, ``FedetrLoss``).
* :mod:`~fedetr.train.config` — the YAML configuration (``load_config``, ``TrainConfig``).
* :mod:`~fedetr.train.data` — parallel simulated streams (``StreamLoader``).
* :mod:`~fedetr.train.module` — the Lightning module (``FedetrTrainModule``).
* :mod:`~fedetr.train.run` — trainer, fit, export (``train``, ``export_weights``); CLI ``fedetr train``.

Nothing is imported here, so the losses can be used without loading Lightning.
"""
