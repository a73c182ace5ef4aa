import numpy as np
import torch

from fedetr.nn.model import FeDeTr
from fedetr.train.calibrate import channel_offsets, peak_logits
from fedetr.train.config import DataConfig

DATA = DataConfig(height=32, width=48, frames_per_video=[20, 60], raw_frames_base=10, raw_frames_cycle=[10])


def test_peak_logits_are_the_local_maxima_of_each_channel():
    logits = torch.full((2, 20, 20), -5.0)
    logits[0, 5, 5], logits[0, 15, 15], logits[1, 10, 3] = 1.0, 2.0, 3.0
    logits[0, 5, 6] = 0.5   # beside a higher peak: not a maximum
    peaks = peak_logits(logits)
    assert sorted(peaks[0][peaks[0] > -5].tolist()) == [1.0, 2.0]
    assert peaks[1][peaks[1] > -5].tolist() == [3.0]


def test_channel_offsets_measure_and_undo_a_per_channel_shift():
    torch.manual_seed(0)
    model = FeDeTr().eval()
    before = channel_offsets(model, DATA, seed=3, windows=4)
    assert abs(before.mean()) < 1e-6
    shift = np.linspace(-2.0, 2.0, 10)
    model.calibrate_logits(1.0, shift.tolist())
    after = channel_offsets(model, DATA, seed=3, windows=4)
    np.testing.assert_allclose(after, before - (shift - shift.mean()), atol=5e-3)  # float32 rounding can move a tie of the max-pool
    model.calibrate_logits(1.0, after.tolist())   # applied, the channels peak alike
    np.testing.assert_allclose(channel_offsets(model, DATA, seed=3, windows=4), 0.0, atol=5e-3)
