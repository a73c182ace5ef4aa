"""Synthetic data engine: planar scenes, camera motion, an event simulator and a frame camera.

* :mod:`~fedetr.simulate.scenes` — textures (:func:`make_scene`, :func:`scene_names`).
* :mod:`~fedetr.simulate.motion` — random 6-DoF trajectories, continuous-time homographies.
* :mod:`~fedetr.simulate.esim` — the streaming event simulator (:class:`EventSimulator`).
* :mod:`~fedetr.simulate.camera` — exposure, gain, clipping and sensor noise of frames.
* :mod:`~fedetr.simulate.sequence` — :func:`simulate_recording`: a :class:`~fedetr.recording.Recording` with ground truth.
* :mod:`~fedetr.simulate.stream` — :class:`TrainingStream`: voxel grids, blurred frames, homographies for training.
* :mod:`~fedetr.simulate.benchmark` — the synthetic Extreme Corner benchmark (:func:`extreme_corner_specs`, :func:`load_sequence`).
"""

from fedetr.simulate.benchmark import SequenceSpec, extreme_corner_specs, load_sequence
from fedetr.simulate.camera import FrameParams
from fedetr.simulate.esim import EventParams, EventSimulator, release_params
from fedetr.simulate.motion import MotionParams, PlanarTrajectory, camera_matrix, random_trajectory, render
from fedetr.simulate.scenes import image_folder, make_scene, scene_names
from fedetr.simulate.sequence import CONDITIONS, Condition, condition, plan_recording, simulate_recording
from fedetr.simulate.stream import StreamConfig, TrainingStream, TrainingWindow

__all__ = ["CONDITIONS", "Condition", "EventParams", "EventSimulator", "FrameParams", "MotionParams",
           "PlanarTrajectory", "SequenceSpec", "StreamConfig", "TrainingStream", "TrainingWindow", "camera_matrix",
           "condition", "extreme_corner_specs", "image_folder", "load_sequence", "make_scene", "plan_recording",
           "random_trajectory", "release_params", "render", "scene_names", "simulate_recording"]
