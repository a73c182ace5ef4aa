"""Pictures of what the detector and trackers do: overlay frames, H.264 videos, trajectory plots.

Conventions: images are ``[H, W, 3]`` uint8 **RGB**; coordinates are pixels on the sensor
(``x`` right, ``y`` down); time is µs. Tracks are rows ``(x, y, t, id)`` -- a structured array with
those fields (see :func:`track_rows`): ``x``/``y`` pixels, ``t`` µs, ``id`` an integer track id.
A :class:`fedetr.track.Tracks` is accepted wherever tracks are. Colours: ON events red, OFF events
blue, each track id has its own fixed colour (:func:`id_colours`) in the videos and in the plots.

* :func:`render_panel`, :func:`side_by_side`, :func:`overlay_frames`: overlay pictures (frame, events,
  keypoints, track tails), one panel per method; :func:`event_image`, :func:`voxel_image`.
* :func:`write_overlay_video`: H.264 MP4 through the ffmpeg binary that ``imageio-ffmpeg`` bundles
  (libx264, yuv420p, so that every browser and player shows it); :func:`write_still`: a small PNG.
* :func:`plot_trajectories`: track trajectories (and ground truth) per method and scene, matplotlib's
  Agg canvas (no display needed).

Every file is written through :func:`fedetr.atomic.atomic_output`: an error never leaves a partial file.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator, Mapping, Sequence

import cv2
import numpy as np

from fedetr.atomic import atomic_output
from fedetr.errors import FedetrError
from fedetr.recording import Homographies, Recording
from fedetr.track import TRACK_DTYPE

ON_COLOUR = (230, 40, 40)
"""RGB colour of ON (+1) events."""
OFF_COLOUR = (40, 90, 255)
"""RGB colour of OFF (-1) events."""
NO_FRAME_GREY = 96
"""Background grey level where a recording has no frames (event-only cameras)."""
TITLE_BAR_PX = 18
"""Height of the title bar above each panel (pixels, before any scaling)."""


class VideoError(FedetrError):
    """A video cannot be written (no frames, frames of different sizes, ffmpeg failed)."""


# ----------------------------------------------------------------------------------- tracks
def track_rows(tracks) -> np.ndarray:
    """The rows of ``tracks`` as a structured array with fields ``x``, ``y`` (float64 pixels),
    ``t`` (int64 µs) and ``id`` (int64), sorted by ``(id, t)``.

    Accepts :class:`fedetr.track.Tracks` (its ``rows``) or any structured array with those fields.
    """
    rows = getattr(tracks, "rows", tracks)
    names = getattr(getattr(rows, "dtype", None), "names", None) or ()
    missing = [f for f in ("x", "y", "t", "id") if f not in names]
    if missing:
        raise FedetrError(f"tracks need fields x, y, t, id; missing {missing} in {type(tracks).__name__}")
    out = np.empty(len(rows), dtype=TRACK_DTYPE)
    for f in ("x", "y", "t", "id"):
        out[f] = rows[f]
    return out[np.lexsort((out["t"], out["id"]))]


class _TrackIndex:
    """Tracks grouped by id for fast "where was each track up to time t" queries."""

    def __init__(self, tracks):
        rows = track_rows(tracks)
        self.ids, starts = np.unique(rows["id"], return_index=True)
        ends = np.append(starts[1:], len(rows))
        self.t = [rows["t"][a:b] for a, b in zip(starts, ends)]
        self.xy = [np.stack([rows["x"][a:b], rows["y"][a:b]], axis=1) for a, b in zip(starts, ends)]
        self.first_t = np.array([t[0] for t in self.t], dtype=np.int64)
        self.last_t = np.array([t[-1] for t in self.t], dtype=np.int64)

    def alive(self, t_start_us: int, t_end_us: int, tail_us: int) -> tuple[np.ndarray, list[np.ndarray]]:
        """Ids with a row in ``[t_start_us, t_end_us]`` and, per id, its positions (``[n, 2]``
        pixels, oldest first) in ``[t_end_us - tail_us, t_end_us]``."""
        candidates = np.flatnonzero((self.first_t <= t_end_us) & (self.last_t >= t_start_us))
        ids, tails = [], []
        for k in candidates:
            hi = int(np.searchsorted(self.t[k], t_end_us, side="right"))
            if hi == 0 or self.t[k][hi - 1] < t_start_us:
                continue
            ids.append(self.ids[k])
            lo = int(np.searchsorted(self.t[k], t_end_us - tail_us, side="left"))
            tails.append(self.xy[k][min(lo, hi - 1):hi])
        return np.asarray(ids, dtype=np.int64), tails


# ----------------------------------------------------------------------------------- images
def id_colours(ids) -> np.ndarray:
    """A fixed, well-spread RGB colour per track id: ``[N]`` ints -> ``[N, 3]`` uint8.

    Hues follow the golden-ratio sequence, so consecutive ids get clearly different colours.
    """
    ids = np.asarray(ids, dtype=np.int64).ravel()
    if not len(ids):
        return np.empty((0, 3), np.uint8)
    hue = np.mod(ids * 0.6180339887498949, 1.0) * 180.0  # OpenCV's 8-bit hue range is 0..179
    hsv = np.stack([hue, np.full_like(hue, 220.0), np.full_like(hue, 255.0)], axis=-1)
    return cv2.cvtColor(hsv.astype(np.uint8)[:, None, :], cv2.COLOR_HSV2RGB)[:, 0, :]


def grey_to_rgb(frame: np.ndarray | None, sensor_size: tuple[int, int]) -> np.ndarray:
    """A grey frame ``[H, W]`` (uint8, or float in 0..255) as ``[H, W, 3]`` uint8 RGB; ``None``
    (event-only recording) gives a uniform :data:`NO_FRAME_GREY` image of ``sensor_size = (W, H)``."""
    if frame is None:
        w, h = sensor_size
        return np.full((h, w, 3), NO_FRAME_GREY, dtype=np.uint8)
    grey = np.clip(np.asarray(frame), 0, 255).astype(np.uint8)
    return np.repeat(grey[:, :, None], 3, axis=2)


def event_image(events: np.ndarray, sensor_size: tuple[int, int], background: np.ndarray | None = None) -> np.ndarray:
    """Events painted by the sign of their net polarity per pixel: ON red, OFF blue.

    Args:
        events: :data:`~fedetr.recording.EVENT_DTYPE` rows (``x``, ``y`` pixels, ``p`` -1/+1).
        sensor_size: ``(width, height)`` in pixels.
        background: optional ``[H, W, 3]`` uint8 RGB image to paint on (copied); default black.

    Returns:
        ``[H, W, 3]`` uint8 RGB image.
    """
    w, h = sensor_size
    image = np.zeros((h, w, 3), np.uint8) if background is None else np.array(background, dtype=np.uint8)
    if len(events):
        net = np.bincount(events["y"].astype(np.int64) * w + events["x"], weights=events["p"], minlength=w * h)
        net = net[: w * h].reshape(h, w)
        image[net > 0] = ON_COLOUR
        image[net < 0] = OFF_COLOUR
    return image


def voxel_image(voxel: np.ndarray, percentile: float = 99.0) -> np.ndarray:
    """A voxel grid ``[B, H, W]`` (net polarity per bin) as an image: the sum over bins, ON red and
    OFF blue on black, with brightness scaled so that the ``percentile`` of ``|sum|`` is full.

    Returns:
        ``[H, W, 3]`` uint8 RGB image.
    """
    voxel = np.asarray(voxel, dtype=np.float32)
    if voxel.ndim != 3:
        raise FedetrError(f"a voxel grid has shape [bins, height, width], got {list(voxel.shape)}")
    net = voxel.sum(axis=0)
    nonzero = np.abs(net[net != 0])
    scale = float(np.percentile(nonzero, percentile)) if nonzero.size else 1.0
    level = np.clip(np.abs(net) / max(scale, 1e-6), 0.0, 1.0)[:, :, None]
    colour = np.where((net > 0)[:, :, None], np.array(ON_COLOUR, np.float32), np.array(OFF_COLOUR, np.float32))
    return (level * colour).astype(np.uint8)


def _title_bar(text: str, width: int, height: int) -> np.ndarray:
    bar = np.zeros((height, width, 3), np.uint8)
    thickness = max(1, round(height / 24))
    font_scale = height / 40.0
    text_width = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, font_scale, thickness)[0][0]
    font_scale *= min(1.0, (width - 14) / max(text_width, 1))  # shrink long titles to fit the panel
    cv2.putText(bar, text, (4, int(height * 0.72)), cv2.FONT_HERSHEY_SIMPLEX, font_scale, (255, 255, 255),
                thickness, cv2.LINE_AA)
    return bar


def render_panel(frame: np.ndarray | None, events: np.ndarray, tracks=None, *, sensor_size: tuple[int, int],
                 t_start_us: int = 0, t_end_us: int = 0, title: str = "", tail_us: int = 250_000,
                 scale: int = 1) -> np.ndarray:
    """One overlay picture: the grey frame, the interval's events in colour, keypoints and tails.

    Args:
        frame: ``[H, W]`` grey frame, or None for event-only recordings.
        events: the events of the interval (:data:`~fedetr.recording.EVENT_DTYPE`).
        tracks: rows ``(x, y, t, id)`` (see :func:`track_rows`) or a prepared index; None draws no tracks.
        sensor_size: ``(width, height)`` in pixels.
        t_start_us, t_end_us: the interval; a track is drawn if it has a row inside it (µs).
        title: text in the bar above the picture (the number of drawn tracks is appended).
        tail_us: the tail joins each track's positions of this last stretch of time (µs); a time
            span, not a count, so that methods writing rows at different rates (per frame, per
            heatmap instant) get tails of the same length.
        scale: integer up-scaling of the picture (nearest neighbour), for readable small sensors.

    Returns:
        ``[TITLE_BAR_PX*scale + H*scale, W*scale, 3]`` uint8 RGB image.
    """
    if scale < 1 or int(scale) != scale:
        raise FedetrError(f"scale must be a positive integer, got {scale}")
    image = event_image(events, sensor_size, grey_to_rgb(frame, sensor_size))
    if scale > 1:
        image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    count = 0
    if tracks is not None:
        index = tracks if isinstance(tracks, _TrackIndex) else _TrackIndex(tracks)
        ids, tails = index.alive(t_start_us, t_end_us, tail_us)
        count = len(ids)
        for colour, path in zip(id_colours(ids).tolist(), tails):
            pts = np.round((path + 0.5) * scale - 0.5).astype(np.int32)
            if len(pts) > 1:
                cv2.polylines(image, [pts], False, colour, max(1, scale // 2), cv2.LINE_AA)
            cv2.circle(image, tuple(int(v) for v in pts[-1]), max(2, scale + 1), colour, -1, cv2.LINE_AA)
    text = f"{title}  {count} tracks" if tracks is not None else title
    return np.concatenate([_title_bar(text, image.shape[1], TITLE_BAR_PX * scale), image], axis=0)


def side_by_side(panels: Iterable[np.ndarray], gap: int = 4) -> np.ndarray:
    """Panels ``[H_i, W_i, 3]`` laid left to right with ``gap`` black pixels between them; shorter
    panels are padded with black at the bottom. Returns ``[max H_i, sum W_i + gap*(n-1), 3]`` uint8."""
    panels = [np.asarray(p, dtype=np.uint8) for p in panels]
    if not panels:
        raise FedetrError("side_by_side needs at least one panel")
    height = max(p.shape[0] for p in panels)
    width = sum(p.shape[1] for p in panels) + gap * (len(panels) - 1)
    out = np.zeros((height, width, 3), np.uint8)
    x = 0
    for p in panels:
        out[: p.shape[0], x:x + p.shape[1]] = p
        x += p.shape[1] + gap
    return out


def overlay_frames(recording: Recording, tracks: Mapping[str, object], *, tail_us: int = 250_000, scale: int = 1,
                   label: str = "", substeps: int = 1, progress: bool = False) -> Iterator[np.ndarray]:
    """Side-by-side pictures, ``substeps`` per detector step of ``recording``, one panel per method.

    Args:
        recording: the recording the tracks were computed on (frames and events are drawn), or a
            :class:`~fedetr.io.stream.RecordingStream` of it.
        tracks: method name -> its tracks (rows ``(x, y, t, id)``), in panel order.
        tail_us, scale: as in :func:`render_panel`.
        label: text put before each panel's title (e.g. the condition name).
        substeps: pictures per step: picture j of a step shows the step's frame, the events of the
            j-th of ``substeps`` equal parts of its window, and every track with a row in the
            step-long stretch of time that ends there (so a method writing rows once per frame
            stays drawn). 10 shows each heatmap instant of the FE-DeTr methods.
        progress: show a tqdm progress bar on stderr.

    Yields:
        ``[H', W', 3]`` uint8 RGB images, all of the same size.
    """
    from tqdm import tqdm

    if substeps < 1 or int(substeps) != substeps:
        raise FedetrError(f"substeps must be a positive integer, got {substeps}")
    indices = {name: _TrackIndex(t) for name, t in tracks.items()}
    steps = tqdm(recording.intervals(), total=recording.interval_count(), desc=f"video {label}".strip(), unit="frame",
                 disable=not progress, leave=False)
    for step in steps:
        length = step.t_end_us - step.t_start_us
        bounds = [step.t_start_us + length * j // substeps for j in range(substeps + 1)]
        cuts = np.searchsorted(step.events["t"], bounds, side="left")
        for j in range(substeps):
            t_end = bounds[j + 1]
            t_s = (t_end - recording.t_start_us) / 1e6
            panels = [render_panel(step.frame, step.events[cuts[j]:cuts[j + 1]], index,
                                   sensor_size=recording.sensor_size, t_start_us=t_end - length,
                                   t_end_us=t_end, tail_us=tail_us, scale=scale,
                                   title=f"{label + ' ' if label else ''}{name}  t={t_s:.2f}s")
                      for name, index in indices.items()]
            yield side_by_side(panels)


# ----------------------------------------------------------------------------------- video
def _even(image: np.ndarray) -> np.ndarray:
    """Pad with black at the right/bottom to even dimensions (yuv420p needs them)."""
    h, w = image.shape[:2]
    if h % 2 == 0 and w % 2 == 0:
        return image
    return np.pad(image, ((0, h % 2), (0, w % 2), (0, 0)))


def _send(writer, data, path: Path) -> None:
    try:
        writer.send(data)
    except OSError as exc:  # imageio-ffmpeg reports a dead ffmpeg process as a broken pipe
        raise VideoError(f"ffmpeg failed: {exc}", path) from exc


def write_overlay_video(path: str | Path, frames: Iterable[np.ndarray], fps: float = 20.0, *,
                        quality: float = 7.0) -> int:
    """Encode RGB pictures as an H.264 MP4 (libx264, yuv420p) with imageio-ffmpeg's bundled ffmpeg.

    Args:
        path: output ``.mp4`` file; written atomically (a temporary file renamed on success).
        frames: ``[H, W, 3]`` uint8 RGB pictures, all of the same size; odd sizes are padded by one
            black row/column to even dimensions.
        fps: frames per second of the video.
        quality: 1 (smallest) .. 10 (best), mapped by imageio-ffmpeg to libx264's CRF.

    Returns:
        The number of frames written.

    Raises:
        VideoError: no frames, frames of different sizes or shapes, or ffmpeg failed.
    """
    import imageio_ffmpeg

    path = Path(path)
    iterator = iter(frames)
    first = next(iterator, None)
    if first is None:
        raise VideoError("no frames to write", path)
    first = _even(np.asarray(first, dtype=np.uint8))
    if first.ndim != 3 or first.shape[2] != 3:
        raise VideoError(f"video frames must be [H, W, 3] RGB, got {list(first.shape)}", path)
    height, width = first.shape[:2]
    count = 0
    with atomic_output(path) as tmp:
        writer = imageio_ffmpeg.write_frames(
            str(tmp), (width, height), fps=float(fps), codec="libx264", pix_fmt_in="rgb24",
            pix_fmt_out="yuv420p", quality=quality, macro_block_size=1, ffmpeg_log_level="error",
            output_params=["-preset", "veryfast", "-threads", "1", "-movflags", "+faststart",
                           "-fflags", "+bitexact", "-flags:v", "+bitexact", "-map_metadata", "-1"])
        try:
            _send(writer, None, path)
            image = first
            while image is not None:
                if image.shape != first.shape:
                    raise VideoError(f"frame {count} has shape {list(image.shape)}, the first had "
                                     f"{list(first.shape)}", path)
                _send(writer, np.ascontiguousarray(image), path)
                count += 1
                image = next(iterator, None)
                if image is not None:
                    image = _even(np.asarray(image, dtype=np.uint8))
        finally:
            writer.close()
    return count


def write_still(path: str | Path, image: np.ndarray, colors: int = 128) -> Path:
    """Save an RGB picture ``[H, W, 3]`` uint8 as a small palette PNG (``colors`` colours, no
    dithering: overlays are mostly flat colours, so 128 look the same at ~1/3 of the RGB file's size).
    Written atomically; returns ``path``."""
    from PIL import Image

    image = np.asarray(image, dtype=np.uint8)
    if image.ndim != 3 or image.shape[2] != 3:
        raise FedetrError(f"a still must be [H, W, 3] RGB, got {list(image.shape)}", path)
    pal = Image.fromarray(np.ascontiguousarray(image)).quantize(colors=colors, method=Image.Quantize.FASTOCTREE,
                                                                 dither=Image.Dither.NONE)
    path = Path(path)
    with atomic_output(path) as tmp:
        pal.save(tmp, format="PNG", optimize=True)
    return path


# ----------------------------------------------------------------------------------- plots
def ground_truth_path(xy0: np.ndarray, t0_us: int, t_us: np.ndarray, homographies: Homographies) -> np.ndarray:
    """Where the scene point seen at pixel ``xy0`` (``[2]``) at ``t0_us`` truly is at times ``t_us``
    (``[N]`` µs), by the ground-truth homographies: ``[N, 2]`` pixels."""
    h = homographies.between(np.full(len(t_us), t0_us), t_us)  # [N, 3, 3]
    p = h @ np.array([xy0[0], xy0[1], 1.0])
    return p[:, :2] / p[:, 2:3]


@dataclass
class TrajectoryScene:
    """One row of a trajectory plot: several methods' tracks on one recording.

    Attributes:
        label: row label (e.g. the condition), put before each panel title.
        tracks: method name -> rows ``(x, y, t, id)`` (see :func:`track_rows`), one panel each.
        sensor_size: ``(width, height)`` in pixels (the axes limits).
        homographies: optional ground truth; each drawn track's true path is added dashed.
        background: optional ``[H, W]`` grey or ``[H, W, 3]`` RGB image shown faintly under the tracks.
    """

    label: str
    tracks: Mapping[str, object]
    sensor_size: tuple[int, int]
    homographies: Homographies | None = None
    background: np.ndarray | None = None


def _draw_scene_panel(ax, name: str, method_tracks, scene: TrajectoryScene, max_tracks: int) -> None:
    w, h = scene.sensor_size
    index = _TrackIndex(method_tracks)
    if scene.background is not None:
        ax.imshow(scene.background, cmap="gray", vmin=0, vmax=255, alpha=0.35,
                  extent=(-0.5, w - 0.5, h - 0.5, -0.5))
    life = index.last_t - index.first_t
    chosen = np.argsort(-life, kind="stable")[:max_tracks]
    for k, colour in zip(chosen, id_colours(index.ids[chosen]) / 255.0):
        xy = index.xy[k]
        ax.plot(xy[:, 0], xy[:, 1], "-", color=colour, lw=1.5)
        ax.plot(xy[0, 0], xy[0, 1], "o", color=colour, ms=3)
        if scene.homographies is not None:  # on top: where the track should have gone
            gt = ground_truth_path(xy[0], int(index.t[k][0]), index.t[k], scene.homographies)
            ax.plot(gt[:, 0], gt[:, 1], "--", color="black", lw=0.7, dashes=(2, 2))
    mean_life = float(life[chosen].mean()) / 1e6 if len(chosen) else 0.0
    label = f"{scene.label} " if scene.label else ""
    ax.set_title(f"{label}{name}: {len(index.ids)} tracks\nlongest {len(chosen)} live {mean_life:.2f} s on average",
                 fontsize=8)
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_aspect("equal")
    ax.tick_params(labelsize=7)
    ax.set_xlabel("x (px)", fontsize=7)
    ax.set_ylabel("y (px)", fontsize=7)


def plot_trajectories(scenes: TrajectoryScene | Sequence[TrajectoryScene], path: str | Path, *,
                      max_tracks: int = 25, title: str = "", dpi: int = 100) -> Path:
    """A PNG of track trajectories in image coordinates: one row per scene, one panel per method.

    The ``max_tracks`` longest-lived tracks of each method are drawn, each in its id colour, with a
    dot at its start. With ground-truth homographies (synthetic recordings) each drawn track's true
    path from its first position is drawn over it as a dashed black line, so drift shows at a glance.

    Args:
        scenes: one :class:`TrajectoryScene` or several (rows).
        path: output PNG file, written atomically.
        max_tracks: tracks drawn per panel.
        title: figure title.
        dpi: resolution of the PNG.

    Returns:
        ``path``.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    scenes = [scenes] if isinstance(scenes, TrajectoryScene) else list(scenes)
    path = Path(path)
    if not scenes or not all(s.tracks for s in scenes):
        raise FedetrError("plot_trajectories needs at least one scene with at least one method's tracks", path)
    n_cols = max(len(s.tracks) for s in scenes)
    aspect = max(s.sensor_size[0] / s.sensor_size[1] for s in scenes)
    fig = Figure(figsize=(3.2 * n_cols * max(aspect, 0.6), 3.1 * len(scenes) + (0.4 if title else 0.0)), dpi=dpi)
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(scenes), n_cols, squeeze=False)
    for row, scene in zip(axes, scenes):
        for ax, (name, method_tracks) in zip(row, scene.tracks.items()):
            _draw_scene_panel(ax, name, method_tracks, scene, max_tracks)
        for ax in row[len(scene.tracks):]:
            ax.set_axis_off()
    if any(s.homographies is not None for s in scenes):
        axes[0][0].plot([], [], "--", color="black", lw=0.7, dashes=(2, 2), label="ground truth")
        axes[0][0].legend(fontsize=7, loc="lower right")
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, format="png", metadata={"Software": None})
    return path
