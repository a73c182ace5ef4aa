"""FE-DeTr keypoints + a tracker, in the configurations the harness compares.

``pipeline``:

* ``"fedetr"`` (default): true local-maximum NMS with sub-pixel refinement; keypoints above
  ``keep_threshold`` (0.8) may continue tracks, only those above ``threshold`` (0.95) start one;
  :class:`~fedetr.track.Tracker` mode ``"fedetr"``.
* ``"refined"``: ``"fedetr"`` with the keypoints corrected on the interval's frame where the network
  saw one (:class:`~fedetr.detect.Detector` ``frame_refinement="snap"``: each keypoint moved to the
  frame's corner next to it by ``cornerSubPix``, that corner filtered with the Lucas-Kanade flow of the
  previous frame's, then carried to its instant at the corner's velocity since the previous frame); a
  keypoint that the frame confirms (moved to one of its corners) starts a track from ``corner_threshold``
  (0.85) of heat, the others from ``threshold``; one on a sharp corner (isotropic gradients, not smeared
  by motion during the exposure) continues a track from
  ``corner_keep_threshold`` (0.6), the others from ``keep_threshold``. The row of a keypoint on a frame
  corner is where the snap put it (:meth:`Tracker.update <fedetr.track.Tracker.update>` ``raw``): the
  tracker's position filter would only lag behind the corner; the track's state is filtered as ever.
  Where the network's frame input is the event image (a blank frame, a recording without frames) its
  tracks are instead carried by Lucas-Kanade flow between event surfaces and born from the keypoints
  (:func:`carry_over_surface`).
* ``"corners"``: ``"refined"`` keeping, on the intervals whose frame the network saw, only the
  keypoints that the frame refinement moved to a frame corner, and bridging gaps of up to
  :data:`CORNERS_WINDOW_US` (90 ms) there: fewer tracks, each one confirmed by the frame, whose
  corner localises it. Intervals without a frame (blank frames, event cameras) are tracked as
  ``"refined"`` tracks them (:func:`carry_over_surface`).
* ``"paper"``: the release's detector post-processing (9x9 block NMS, > 0.95, integer pixels)
  with the paper's tracker (4 px, 12 ms, nearest wins).
* ``"release"``: the same detector with the release's ``CornerTracker`` (5 px, time tolerance =
  the first frame interval, stored corners re-emitted).

``ablation`` ("events-only" / "frames-only") zeroes one input of the network, "event-image" puts
the event-count image in place of the frame, and ``input_scale`` resizes the network input (see
:class:`fedetr.detect.Detector`). Without an ablation, every pipeline shares the detector's
blank-frame fallback (a frame with no texture is replaced by the event image): it changes the
network's input, not the pipelines, and the release fires nothing on a frame clipped white. So does
the hot-pixel filter (``hot_pixels``): the network does not see the events of pixels that fire far
more than their neighbours (:func:`fedetr.events.hot_pixels`). Where the network's frame input is the
event image, fedetr's pipelines (not the paper's or the release's) drop the keypoints on isolated
events with any weights but the released ones (``min_event_pixels``, :class:`~fedetr.detect.Detector`).
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from fedetr.detect import DETECTION_THRESHOLD, KEEP_THRESHOLD, Detector, Heatmaps, Keypoints
from fedetr.errors import ConfigError
from fedetr.flow import lk_flow
from fedetr.recording import MAX_EVENT_WINDOW_US, Recording
from fedetr.track import Tracker, Tracks, concat_rows

PIPELINES = ("fedetr", "refined", "corners", "paper", "release")
CORNER_THRESHOLD = 0.85
"""Default birth score of the ``refined`` and ``corners`` pipelines' keypoints on a frame corner (README,
"Frame refinement")."""
CORNER_KEEP_THRESHOLD = 0.6
"""Default lowest heat of the ``refined`` and ``corners`` pipelines' keypoints on a sharp frame corner
(:attr:`~fedetr.detect.Keypoints.on_sharp_corner`) that continue a track (README, "Frame refinement")."""
CORNERS_WINDOW_US = 90_000
"""The ``corners`` pipeline's tracker memory (µs) on intervals with a frame (on the others the tracker's,
60 ms): its confirmed keypoints come in sparser instants and are safe to bridge further (README,
"Frame-confirmed keypoints")."""
SNAPPED = ("refined", "corners")
"""The pipelines that move keypoints to the frame's corners."""
OURS = ("fedetr",) + SNAPPED
"""The pipelines with fedetr's post-processing (local maxima, sub-pixel, keep < birth) and tracker."""
CARRY_MIN_DISTANCE_PX = 7.0
"""Where ``refined`` and ``corners`` carry their tracks over event surfaces: a keypoint starts a track only
this far (px) from every carried track and from every keypoint of higher heat that starts one (as
Shi-Tomasi+LK's ``min_distance``)."""
CARRY_WINDOW_PX = 21
"""Side (px) of the Lucas-Kanade window that carries tracks over event surfaces (as Shi-Tomasi+LK's)."""
CARRY_FB_PX = 1.0
"""Largest forward-backward error (px) of a track carried over event surfaces; a larger one ends it."""


def tracked_keypoints(keypoints: Keypoints, keep_threshold: float, corner_keep_threshold: float | None = None,
                      frame_corners_only: bool = False) -> Keypoints:
    """The keypoints that fedetr's pipelines hand their tracker: heat above ``keep_threshold`` or, given
    ``corner_keep_threshold``, on a sharp frame corner with heat above that; with ``frame_corners_only``
    (``corners`` on an interval with a frame) only those the frame refinement moved to a frame corner."""
    kept = keypoints.score > keep_threshold
    if corner_keep_threshold is not None:
        kept |= keypoints.on_sharp_corner & (keypoints.score > corner_keep_threshold)
    if frame_corners_only:
        kept &= keypoints.on_frame_corner
    return keypoints.subset(kept)


def carry_over_surface(tracker: Tracker, previous: Heatmaps | None, heatmaps: Heatmaps,
                       keypoints: list[Keypoints], birth_threshold: float, *, window_px: int = CARRY_WINDOW_PX,
                       fb_threshold_px: float = CARRY_FB_PX) -> np.ndarray:
    """Track rows of one interval whose frame is blank (the network's frame input was the event image),
    the ``refined`` and ``corners`` pipelines' way: every live track is carried by Lucas-Kanade flow from the
    event surface of the ``previous`` interval to this one's (:attr:`~fedetr.detect.Heatmaps.event_surface`,
    :func:`~fedetr.flow.lk_flow`: ``window_px`` square, forward-backward check ``fb_threshold_px``) and
    gets one row at the interval's end; a track the flow loses ends. The network's keypoints (all channels,
    ``keypoints``) with heat from ``birth_threshold`` start tracks at least :data:`CARRY_MIN_DISTANCE_PX` from
    the others, highest heat first, also at the interval's end. Without a previous surface (the first
    interval) only births.

    Why: an event image misses a corner now and then, and the tracker bridges such gaps along its
    prediction; on blank frames the tracks then slip behind the scene by 1-2 px per 100 ms (README,
    "Tracks over blank frames"). The surface keeps the corner's texture from one interval to the next.
    """
    if heatmaps.event_surface is None:
        raise ConfigError("carry_over_surface needs the heatmaps' event surface (Detector(event_surfaces=True))")
    t_end = int(heatmaps.t_us[-1])
    rows, carried = [], np.empty((0, 2))
    if previous is not None and previous.event_surface is not None:
        ids, x, y = tracker.live(int(previous.t_us[-1]))
        moved, ok = lk_flow(previous.event_surface, heatmaps.event_surface, np.column_stack([x, y]),
                            win_size=window_px, fb_threshold_px=fb_threshold_px)
        carried = moved[ok].astype(np.float64)
        rows.append(tracker.carry(ids[ok], carried[:, 0], carried[:, 1], t_end))
    x, y, score = (np.concatenate([getattr(k, name) for k in keypoints] + [np.empty(0, np.float32)])
                   for name in ("x", "y", "score"))
    births = spread_out(x, y, score, birth_threshold, carried, CARRY_MIN_DISTANCE_PX)
    rows.append(tracker.update(x[births], y[births], np.full(len(births), t_end), score[births]))
    return concat_rows(rows)


def spread_out(x: np.ndarray, y: np.ndarray, score: np.ndarray, threshold: float, taken: np.ndarray,
               min_distance_px: float) -> np.ndarray:
    """Indices of the points ``(x, y)`` ``[K]`` (px) with ``score`` from ``threshold`` that lie at least
    ``min_distance_px`` from every point of ``taken`` ``[T, 2]`` and from every chosen point of higher score
    (highest score first, as ``goodFeaturesToTrack``'s ``minDistance``)."""
    from scipy.spatial import cKDTree

    order = np.argsort(-score, kind="stable")
    order = order[score[order] >= threshold]
    if len(taken) and len(order):
        distance, _ = cKDTree(taken).query(np.column_stack([x[order], y[order]]))
        order = order[distance >= min_distance_px]
    chosen, cells = [], {}  # grid of cell size min_distance_px: a conflict lies in the 3x3 cells around
    for i in order:
        cx, cy = int(np.floor(x[i] / min_distance_px)), int(np.floor(y[i] / min_distance_px))
        near = (j for dx in (-1, 0, 1) for dy in (-1, 0, 1) for j in cells.get((cx + dx, cy + dy), ()))
        if any(np.hypot(x[i] - x[j], y[i] - y[j]) < min_distance_px for j in near):
            continue
        cells.setdefault((cx, cy), []).append(i)
        chosen.append(i)
    return np.asarray(chosen, dtype=np.int64)


def birth_scores(keypoints: Keypoints, birth_threshold: float, corner_birth: float | None = None) -> np.ndarray | None:
    """``[K]`` lowest heat at which each keypoint may start a track: ``min(corner_birth, birth_threshold)`` on
    a frame corner, ``birth_threshold`` elsewhere; None (the tracker's own) without ``corner_birth``."""
    if corner_birth is None:
        return None
    return np.where(keypoints.on_frame_corner, min(corner_birth, birth_threshold), birth_threshold)


@functools.lru_cache(maxsize=4)
def _model(weights: str | None, device: str):
    from fedetr.nn.export import load_network

    return load_network(weights, device=device)


def track_fedetr_pipelines(recording: Recording, pipelines=PIPELINES, *, weights: str | Path | None = None,
                           ablation: str | None = None, threshold: float = DETECTION_THRESHOLD,
                           keep_threshold: float = KEEP_THRESHOLD, corner_threshold: float = CORNER_THRESHOLD,
                           corner_keep_threshold: float = CORNER_KEEP_THRESHOLD, device: str = "cpu",
                           tracker_options: dict | None = None, input_scale: float = 1.0,
                           interval_us: int | None = None, events_per_interval: int | None = None,
                           max_interval_us: int | None = MAX_EVENT_WINDOW_US, hot_pixels="auto",
                           min_event_pixels: int | str | None = "auto", progress=None) -> dict[str, Tracks]:
    """Run the network once over ``recording`` and track its heatmaps with several ``pipelines``.

    The pipelines differ only after the network (NMS, thresholds, tracker), so sharing its
    heatmaps gives the same tracks as separate runs at a fraction of the cost.

    Args:
        recording: frames + events (or events only: frame = 0, windows as :class:`~fedetr.detect.Detector`);
            a :class:`~fedetr.io.stream.RecordingStream` gives the same tracks with one piece in memory.
        pipelines: names from :data:`PIPELINES` (module docstring).
        weights: checkpoint path (the released ``.ckpt`` or ours); None: the shipped weights.
        ablation: None, ``"events-only"``, ``"frames-only"`` or ``"event-image"``.
        threshold: birth score (``fedetr``, ``refined``, ``corners``) / detection threshold (``paper``, ``release``).
        keep_threshold: ``fedetr``, ``refined`` and ``corners`` only: lowest score that may continue a track.
        corner_threshold: ``refined`` and ``corners``: birth score of keypoints moved to a frame corner, used as
            ``min(threshold, max(keep_threshold, corner_threshold))``.
        corner_keep_threshold: ``refined`` and ``corners``: lowest score of keypoints on a sharp frame corner
            that may continue a track, used as ``min(keep_threshold, corner_keep_threshold)``.
        device: torch device of the network.
        tracker_options: extra :class:`~fedetr.track.Tracker` arguments (all pipelines; a ``window_us``
            there is also ``corners``' memory on intervals with a frame).
        input_scale: resize factor of the network input (keypoints stay in sensor pixels).
        interval_us, events_per_interval: recordings without frames: the detector's event window
            (µs or events; default :data:`~fedetr.recording.EVENTS_PER_PIXEL` per sensor pixel).
        max_interval_us: recordings without frames: windows of events end after this many µs
            (default :data:`~fedetr.recording.MAX_EVENT_WINDOW_US`; None: never).
        hot_pixels: pixels whose events the network does not see (:class:`~fedetr.detect.Detector`):
            ``"auto"`` (found in the first 2 s, then in every 2 s again), a ``[H, W]`` bool mask, or None.
        min_event_pixels: ``fedetr``, ``refined`` and ``corners``: where the network's frame input is the
            event image, keypoints with fewer pixels with events in their 5x5 window are dropped
            (:class:`~fedetr.detect.Detector`; ``"auto"``: 5, none for the released weights; None or 0:
            none); the paper's and the release's pipelines keep them.
        progress: optional callable called once per frame (once per window without frames).

    Returns:
        pipeline name → :class:`Tracks` (µs on the recording's time axis).
    """
    unknown = [p for p in pipelines if p not in PIPELINES]
    if unknown or not pipelines:
        raise ConfigError(f"unknown FE-DeTr pipeline(s) {unknown}; choose from {', '.join(PIPELINES)}")
    if not 0 < keep_threshold <= threshold < 1:
        raise ConfigError(f"need 0 < keep_threshold <= threshold < 1, got {keep_threshold} and {threshold}")
    if not 0 < corner_threshold < 1:
        raise ConfigError(f"need 0 < corner_threshold < 1, got {corner_threshold}")
    if not 0 < corner_keep_threshold < 1:
        raise ConfigError(f"need 0 < corner_keep_threshold < 1, got {corner_keep_threshold}")
    corner_birth = min(threshold, max(keep_threshold, corner_threshold))
    corner_keep = min(keep_threshold, corner_keep_threshold)
    corners_window = (tracker_options or {}).get("window_us", CORNERS_WINDOW_US)
    model = _model(None if weights is None else str(weights), str(device))
    detector = dict(ablation=ablation, device=device, input_scale=input_scale, interval_us=interval_us,
                    events_per_interval=events_per_interval, max_interval_us=max_interval_us, hot_pixels=hot_pixels,
                    event_surfaces=any(p in SNAPPED for p in pipelines))
    stages = {}
    for p in pipelines:
        opts = dict(tracker_options or {})
        if p in OURS:
            det = Detector(model, threshold=corner_keep if p in SNAPPED else keep_threshold, nms="local",
                           subpixel="centroid",
                           frame_refinement="snap" if p in SNAPPED else None, min_event_pixels=min_event_pixels,
                           **detector)
            opts.setdefault("keep_score", corner_keep if p in SNAPPED else keep_threshold)
            opts.setdefault("birth_score", threshold)
        else:
            det = Detector(model, threshold=threshold, nms="block", subpixel=None, min_event_pixels=None, **detector)
            if p == "release":
                opts.setdefault("window_us", recording.first_frame_interval_us())
        stages[p] = (det, Tracker("fedetr" if p in OURS else p, **opts), [])
    network = next(iter(stages.values()))[0]
    if progress is not None and recording.steps_follow_frames:
        progress()  # once per frame, like the frame methods: the first frame only opens the first window
    previous = None
    for hm in network.heatmaps(recording):
        for p, (det, tracker, chunks) in stages.items():
            confirming = p == "corners" and hm.frame is not None
            if p in SNAPPED and hm.event_pixels is not None:
                kps = [tracked_keypoints(kp, keep_threshold) for kp in det.keypoints(hm)]
                chunks.append(carry_over_surface(tracker, previous, hm, kps, tracker.birth_score))
                continue
            for kp in det.keypoints(hm):
                if p in OURS:
                    kp = tracked_keypoints(kp, keep_threshold, corner_keep if p in SNAPPED else None, confirming)
                births = birth_scores(kp, tracker.birth_score, corner_birth if p in SNAPPED else None)
                chunks.append(tracker.update(kp.x, kp.y, kp.t, kp.score, births,
                                             corners_window if confirming else None,
                                             kp.on_frame_corner if p in SNAPPED else None))
        previous = hm
        if progress is not None:
            progress()
    hot = None if network.hot_pixel_mask is None else int(network.hot_pixel_mask.sum())
    return {p: Tracks(concat_rows(chunks), recording.sensor_size,
                      {"method": "fedetr" if p == "fedetr" else f"fedetr-{p}", "ablation": ablation,
                       "tracker": tracker.config, "threshold": threshold,
                       "keep_threshold": keep_threshold if p in OURS else None,
                       "corner_threshold": corner_birth if p in SNAPPED else None,
                       "corner_keep_threshold": corner_keep if p in SNAPPED else None,
                       "frame_window_us": corners_window if p == "corners" else None,
                       "input_scale": input_scale, "hot_pixels": hot,
                       "min_event_pixels": det.min_event_pixels if p in OURS else None})
            for p, (det, tracker, chunks) in stages.items()}


def track_fedetr(recording: Recording, *, pipeline: str = "fedetr", **options) -> Tracks:
    """One pipeline of :func:`track_fedetr_pipelines` (same options)."""
    return track_fedetr_pipelines(recording, (pipeline,), **options)[pipeline]
