"""Heat levels per heatmap channel after training (fedetr's addition; not in the paper).

A network trained on corner targets is surest of its keypoints in the middle of an interval, where
events on both sides pin them down, and least sure at its two ends: its peaks there are lower (in
``docs/MODEL_CARD.md``: a logit about 1.5 lower at channels 0 and 9 than at channel 4). One
threshold then keeps keypoints in the middle channels only, which leaves gaps of about 0.7 interval
in every track; the paper's tracker (12 ms window) can then follow no track at all.
:func:`channel_offsets` measures, on simulated training windows (never on a benchmark), a logit
offset per channel that gives every channel the same peak level; :meth:`FeDeTr.calibrate_logits
<fedetr.nn.model.FeDeTr.calibrate_logits>` folds it into the weights.
"""

from __future__ import annotations

from itertools import islice

import numpy as np
import torch
import torch.nn.functional as F

from fedetr.nn.model import FeDeTr
from fedetr.simulate.stream import TrainingStream
from fedetr.train.config import DataConfig
from fedetr.train.data import scene_list, stream_config

PEAK_QUANTILE = 0.9
"""Which level of a channel's peaks is made equal across channels (a high one: where thresholds sit)."""


def peak_logits(logits: torch.Tensor, size: int = 9) -> list[np.ndarray]:
    """Logits at the local maxima (``size x size`` windows) of each channel.

    Args:
        logits: ``[N, H, W]`` one interval's logits.
        size: NMS window (pixels).

    Returns:
        N float32 arrays, one per channel, of the logits at its local maxima.
    """
    x = logits[:, None]
    peak = (x == F.max_pool2d(x, size, stride=1, padding=size // 2))[:, 0]
    return [logits[k][peak[k]].cpu().numpy() for k in range(len(logits))]


@torch.no_grad()
def channel_offsets(model: FeDeTr, data: DataConfig, *, seed: int, windows: int = 200,
                    quantile: float = PEAK_QUANTILE) -> np.ndarray:
    """Logit offsets ``[N]`` that give the channels of ``model`` equal peak levels.

    Runs the model over ``windows`` simulated windows of the training data ``data`` (streams of
    ``seed``, recurrent state reset at each new video), takes the ``quantile`` of each channel's
    local-maximum logits and returns ``mean(q) - q_k``: added to channel ``k``, all channels share
    that level, and their mean is unchanged.
    """
    stream = TrainingStream(scene_list(data), stream_config(data, data.raw_frames_base), seed=seed)
    model = model.eval()
    peaks: list[list[np.ndarray]] = [[] for _ in range(model.config.num_heatmaps)]
    for window in islice(stream, windows):
        if window.first:
            model.reset_state()
        logits = model(torch.from_numpy(window.frame)[None, None], torch.from_numpy(window.voxels)[None])[0]
        for k, values in enumerate(peak_logits(logits)):
            peaks[k].append(values)
    levels = np.array([np.quantile(np.concatenate(p), quantile) for p in peaks])
    return levels.mean() - levels
