"""One harness for every method: run it on recordings, evaluate, and build the benchmark tables.

Methods (:data:`METHODS`), each ``track(recording, **options) -> Tracks``:

=====================  ==========================================================================
``fedetr``             FE-DeTr detector (sub-pixel, true local-maximum NMS) + our tracker
                       (``Tracker("fedetr")``: predicted motion, one-to-one, keep < birth score)
``fedetr-refined``     ``fedetr`` with each keypoint moved to the frame's corner next to it
                       (``cornerSubPix``) and carried to its instant at that corner's velocity
                       since the previous frame (:class:`~fedetr.detect.Detector` ``frame_refinement="snap"``);
                       where the frame is blank or missing, tracks carried by Lucas-Kanade flow between
                       event surfaces (:func:`~fedetr.baselines.fedetr.carry_over_surface`)
``fedetr-corners``     ``fedetr-refined`` keeping, where the network saw a frame, only the keypoints
                       moved to one of its corners (fewer, more precise tracks)
``fedetr-paper``       the release's detector (block NMS, > 0.95) + the paper's tracker (4 px, 12 ms)
``fedetr-release``     the release's pipeline: 9x9 block NMS > 0.95 + ``Tracker("release")``
``fedetr-x2``          ``fedetr`` with the network input upsampled 2x (``input_scale=2``)
``fedetr-events-only`` FE-DeTr with the frame set to 0 (ablation), our tracker
``fedetr-frames-only`` FE-DeTr with the voxel grid set to 0 (ablation), our tracker
``fedetr-event-image`` FE-DeTr with the frame replaced by the event-count image (what recordings
                       without frames get), our tracker
``shitomasi-lk``       Shi-Tomasi + Lucas-Kanade without pyramid (OpenCV), as in the paper
``xfeat``              XFeat matched frame to frame (needs ``fedetr[xfeat]``)
``superpoint``         SuperPoint matched frame to frame, with the user's own ``superpoint_v1.pth``
                       (``superpoint_weights``; fedetr ships and downloads no SuperPoint weights)
=====================  ==========================================================================

:func:`evaluate` gives the released protocol's numbers (and the ground-truth ones when the
recordings carry homographies); :func:`run_benchmark` runs methods on the synthetic Extreme Corner
benchmark and :func:`write_tables` writes Table I as Markdown, CSV, JSON and a PNG plot.
"""

from __future__ import annotations

import csv
import functools
import io
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from fedetr.atomic import atomic_output
from fedetr.errors import ConfigError, FedetrError
from fedetr.metrics import DEFAULT_INTERVAL_US, DEFAULT_MULTIPLIERS, delta_ts_us, gt_metrics, homography_metrics
from fedetr.recording import Recording
from fedetr.track import Tracks

BENCHMARK_INTERVAL_US = 25_000
"""δt base of the synthetic benchmark: its frames are exactly 25 ms apart (100 ms for blur)."""


@dataclass(frozen=True)
class Method:
    """A tracking method of the harness.

    Attributes:
        name: the ``--method`` name.
        help: one line.
        needs_weights: it runs the FE-DeTr network (``weights`` path or the shipped default).
        track: ``track(recording, weights=..., progress=..., **options) -> Tracks``.
        pipeline, ablation, input_scale: for FE-DeTr methods, the :mod:`fedetr.baselines.fedetr`
            pipeline, network ablation and input scale (methods with the same ablation and input
            scale share one network pass).
        user_weights: it needs the user's own weights file, none ships (SuperPoint): ``weights`` of
            :func:`run_method`, ``superpoint_weights`` of :func:`run_methods` and :func:`run_benchmark`.
    """

    name: str
    help: str
    needs_weights: bool
    track: Callable[..., Tracks]
    pipeline: str | None = None
    ablation: str | None = None
    input_scale: float = 1.0
    user_weights: bool = False


def _fedetr(name: str, help: str, pipeline: str, ablation: str | None, input_scale: float = 1.0) -> Method:
    def track(recording: Recording, *, weights=None, progress=None, **options) -> Tracks:
        from fedetr.baselines.fedetr import track_fedetr

        options.setdefault("input_scale", input_scale)
        return track_fedetr(recording, weights=weights, pipeline=pipeline, ablation=ablation,
                            progress=progress, **options)
    return Method(name, help, True, track, pipeline, ablation, input_scale)


def _baseline(name: str):
    def track(recording: Recording, *, weights=None, progress=None, **options) -> Tracks:
        from fedetr import baselines

        fn = {"shitomasi-lk": baselines.track_shitomasi_lk, "xfeat": baselines.track_xfeat,
              "superpoint": baselines.track_superpoint}[name]
        if name == "superpoint":
            options["weights"] = weights
        return fn(recording, progress=progress, **options)
    return track


METHODS: dict[str, Method] = {m.name: m for m in [
    _fedetr("fedetr", "FE-DeTr + sub-pixel keypoints + predictive one-to-one tracker", "fedetr", None),
    _fedetr("fedetr-refined", "fedetr, keypoints moved to the frame's corner next to them (cornerSubPix) and "
            "carried at its motion since the previous frame; those on a corner start tracks from 0.85 of heat; "
            "on blank frames and without frames tracks carried by Lucas-Kanade flow between event surfaces "
            "(default)", "refined", None),
    _fedetr("fedetr-corners", "fedetr-refined keeping, on frames the network saw, only the keypoints on a frame "
            "corner: fewer, more precise tracks", "corners", None),
    _fedetr("fedetr-paper", "FE-DeTr, block NMS > 0.95 + the paper's nearest-neighbour tracker (4 px, 12 ms)",
            "paper", None),
    _fedetr("fedetr-release", "the release's pipeline: block NMS 9, > 0.95, CornerTracker 5 px", "release", None),
    _fedetr("fedetr-x2", "fedetr with the network input upsampled 2x (more keypoints, for small sensors; 4x the compute)",
            "fedetr", None, 2.0),
    _fedetr("fedetr-events-only", "FE-DeTr ablation: frames set to zero", "fedetr", "events-only"),
    _fedetr("fedetr-frames-only", "FE-DeTr ablation: voxel grids set to zero", "fedetr", "frames-only"),
    _fedetr("fedetr-event-image", "FE-DeTr with event-count images for frames (as event-only cameras get)",
            "fedetr", "event-image"),
    Method("shitomasi-lk", "Shi-Tomasi corners + Lucas-Kanade flow without pyramid (OpenCV)", False,
           _baseline("shitomasi-lk")),
    Method("xfeat", "XFeat keypoints matched frame to frame (extra fedetr[xfeat])", False, _baseline("xfeat")),
    Method("superpoint", "SuperPoint keypoints matched frame to frame (your own superpoint_v1.pth)", False,
           _baseline("superpoint"), user_weights=True),
]}


def _check_methods(names: Sequence[str]) -> None:
    unknown = [m for m in names if m not in METHODS]
    if unknown:
        raise ConfigError(f"unknown method(s) {', '.join(unknown)}; choose from {', '.join(METHODS)}")


def _stamp(tracks: Tracks, name: str, recording: Recording) -> Tracks:
    tracks.metadata.update(method=name, source=recording.source)
    if tracks.sensor_size is None:
        tracks.sensor_size = recording.sensor_size
    return tracks


def run_method(name: str, recording: Recording, *, weights=None, progress=None, **options) -> Tracks:
    """Run method ``name`` on ``recording``; ``progress`` is called once per frame.

    ``weights`` is the method's weights file: the FE-DeTr checkpoint (None: the shipped default) or,
    for ``superpoint``, the user's SuperPoint ``.pth`` (required).
    """
    _check_methods([name])
    return _stamp(METHODS[name].track(recording, weights=weights, progress=progress, **options), name, recording)


def _passes(names: Sequence[str]) -> tuple[list[str], dict[tuple, list[str]]]:
    """Methods run alone, and FE-DeTr methods grouped by (ablation, input scale): one network pass each."""
    alone, groups = [], {}
    for n in names:
        m = METHODS[n]
        if m.pipeline is None:
            alone.append(n)
        else:
            groups.setdefault((m.ablation, m.input_scale), []).append(n)
    return alone, groups


def run_methods(names: Sequence[str], recording: Recording, *, weights=None, superpoint_weights=None,
                device: str = "cpu", progress=None) -> dict[str, tuple[Tracks, float]]:
    """Run several methods on ``recording``: name → ``(tracks, seconds)``.

    ``weights`` is the FE-DeTr checkpoint (None: the shipped default), ``superpoint_weights`` the
    user's SuperPoint ``.pth`` (needed for ``superpoint`` only). FE-DeTr methods with the same
    ablation and input scale share one network pass; each is charged an equal share of its time.
    ``device``: the torch device of their network.
    ``progress`` is called once per frame of each pass (:func:`count_passes` of them).
    """
    from fedetr.baselines.fedetr import track_fedetr_pipelines

    _check_methods(names)
    out = {}
    alone, groups = _passes(names)
    for n in alone:
        t0 = time.perf_counter()
        tr = run_method(n, recording, weights=superpoint_weights if METHODS[n].user_weights else weights,
                        progress=progress)
        out[n] = (tr, time.perf_counter() - t0)
    for (ablation, input_scale), group in groups.items():
        t0 = time.perf_counter()
        res = track_fedetr_pipelines(recording, [METHODS[n].pipeline for n in group], weights=weights,
                                     ablation=ablation, input_scale=input_scale, device=device, progress=progress)
        share = (time.perf_counter() - t0) / len(group)
        for n in group:
            out[n] = (_stamp(res[METHODS[n].pipeline], n, recording), share)
    return {n: out[n] for n in names}


def count_passes(names: Sequence[str]) -> int:
    """How many passes over a recording :func:`run_methods` makes for ``names``."""
    alone, groups = _passes(names)
    return len(alone) + len(groups)


def evaluate(tracks: Tracks | Sequence[Tracks], recordings: Recording | Sequence[Recording] | None = None, *,
             interval_us: int = DEFAULT_INTERVAL_US, multipliers: Sequence[float] = DEFAULT_MULTIPLIERS,
             **protocol) -> dict:
    """The released protocol's metrics (pooled) plus, when every recording has GT homographies, ``"gt"``.

    ``protocol`` goes to :func:`fedetr.metrics.homography_metrics` (window, RANSAC, integer
    truncation, ...). Returns a JSON-ready dict with ``rpe_px``, ``rfm``, ``matched_features``,
    ``n_pairs``, ``static_fraction`` (keyed by δt µs as strings), ``track_time_s``, ``degenerate``,
    ``settings`` and optionally ``gt`` (see :func:`fedetr.metrics.gt_metrics`).
    """
    files = [tracks] if isinstance(tracks, Tracks) else list(tracks)
    out = homography_metrics(files, interval_us=interval_us, multipliers=multipliers, **protocol).to_dict()
    if recordings is not None:
        recs = [recordings] if isinstance(recordings, Recording) else list(recordings)
        if all(r.homographies is not None for r in recs):
            out["gt"] = gt_metrics(files, recs, interval_us=interval_us, multipliers=multipliers)
    return out


# --------------------------------------------------------------------------- benchmark
def _sequence_scores(tracks: Tracks, truth: Recording, interval_us: int) -> dict:
    """One sequence's ground-truth cells at the δt nearest 100 ms (the pooled table's :func:`_gt_key`):
    ``gt_median_px``, ``gt_within_3px`` (None without pairs) and ``n_tracks_longer_0.1s``; {} without
    ground truth."""
    if truth.homographies is None:
        return {}
    g = _gt_key({"interval_us": interval_us})
    gt = gt_metrics(tracks, truth, interval_us=interval_us, multipliers=(_gt_multiplier(interval_us),))
    at = gt["per_delta_t"][g]
    return {"gt_delta_t_us": int(g), "gt_median_px": at["median_px"], "gt_within_3px": at["within_px"]["3"],
            "n_tracks_longer_0.1s": gt["n_tracks_longer"]}


def run_benchmark(specs, methods: Sequence[str], *, weights=None, superpoint_weights=None,
                  interval_us: int = BENCHMARK_INTERVAL_US, load=None, progress: bool = False,
                  track_dir: Path | None = None, run_dir: Path | None = None, resume: bool = False,
                  device: str = "cpu") -> dict:
    """Run ``methods`` on every sequence of ``specs`` and evaluate them pooled per condition.

    Args:
        specs: :class:`fedetr.simulate.benchmark.SequenceSpec` list (``extreme_corner_specs(mini)``).
        methods: method names (see :data:`METHODS`).
        weights: FE-DeTr checkpoint path (None: the shipped default).
        superpoint_weights: the user's SuperPoint ``.pth``, for the ``superpoint`` method.
        interval_us: δt base (25 ms: the benchmark's frame interval).
        load: ``spec -> Recording`` (default :func:`fedetr.simulate.benchmark.load_sequence`).
        progress: tqdm bars on stderr: over sequences, and over the frames of the running sequence's passes.
        track_dir: if given, every track file is written there as ``<method>/<sequence>.csv``.
        run_dir: if given, every (sequence, method) run is kept there as
            ``<method>/<sequence cache name>.h5`` (fedetr HDF5 tracks, exact), stamped with what made
            it (:func:`_run_stamp`: sequence, weights digest, fedetr version) and its seconds.
        resume: reuse the runs in ``run_dir`` whose stamp matches instead of running them again, so
            that a long benchmark survives an interruption; the tables are the same as in one go.
        device: torch device of the FE-DeTr network (a stored run does not say which device made it).

    Returns:
        ``{"interval_us", "methods", "conditions": {condition: {method: evaluate(...) + "seconds"}},
        "sequences": [{"name", "condition", "method", "seconds", "n_rows", "n_tracks"}]}``.
    """
    from tqdm import tqdm

    from fedetr.io.tracks import write_tracks

    if load is None:
        from fedetr.simulate.benchmark import load_sequence as load
    _check_methods(methods)
    digests = _weights_digests(methods, weights, superpoint_weights)
    per_cond: dict[str, dict[str, list]] = {}
    seq_rows = []
    bar = tqdm(total=len(specs), desc="benchmark", unit="sequence", disable=not progress)
    for spec in specs:
        bar.set_postfix_str(spec.name)
        rec = load(spec)
        runs = {m: _stored_run(run_dir, m, spec, digests) for m in methods} if resume and run_dir else {}
        runs = {m: r for m, r in runs.items() if r is not None}
        for tr, _ in runs.values():
            tr.metadata["source"] = rec.source
        todo = [m for m in methods if m not in runs]
        if todo:
            n_frames = len(rec.frames) if rec.frames is not None else None
            steps = tqdm(total=None if n_frames is None else n_frames * count_passes(todo), desc="  frames",
                         unit="frame", leave=False, disable=not progress)
            done = run_methods(todo, rec, weights=weights, superpoint_weights=superpoint_weights, device=device,
                               progress=steps.update)
            steps.close()
            for m, (tr, dt) in done.items():
                if run_dir is not None:
                    stored = Tracks(tr.rows, tr.sensor_size, {**tr.metadata, "benchmark_run": {
                        **_run_stamp(m, spec, digests), "seconds": dt}})
                    write_tracks(stored, _run_path(run_dir, m, spec))
                runs[m] = (tr, dt)
        truth = _ground_truth_only(rec)
        for m in methods:
            tr, dt = runs[m]
            if track_dir is not None:
                write_tracks(tr, Path(track_dir) / m / f"{spec.name.replace('/', '_')}.csv")
            per_cond.setdefault(spec.condition, {}).setdefault(m, []).append((tr, truth, dt))
            seq_rows.append({"name": spec.name, "condition": spec.condition, "method": m, "seconds": dt,
                             "n_rows": len(tr), "n_tracks": tr.n_tracks, **_sequence_scores(tr, truth, interval_us)})
        bar.update()
    bar.close()
    conditions = {}
    for cond, by_m in per_cond.items():
        conditions[cond] = {}
        for m, items in by_m.items():
            res = evaluate([i[0] for i in items], [i[1] for i in items], interval_us=interval_us)
            res["seconds"] = float(sum(i[2] for i in items))
            conditions[cond][m] = res
    return {"interval_us": int(interval_us), "methods": list(methods), "conditions": conditions,
            "sequences": seq_rows}


def _ground_truth_only(rec: Recording) -> Recording:
    """``rec`` without its events, frames and IMU: all the evaluation needs, for a fraction of the memory."""
    return Recording(rec.events[:0], rec.sensor_size, homographies=rec.homographies, metadata=rec.metadata)


def _file_digest(path) -> str:
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _weights_kind(method: str) -> str | None:
    """Which weights file ``method`` runs with: "fedetr", "superpoint" (the user's) or None."""
    m = METHODS[method]
    return "fedetr" if m.needs_weights else "superpoint" if m.user_weights else None


def _weights_digests(methods: Sequence[str], weights, superpoint_weights) -> dict[str, str]:
    """SHA-256 of the weights files that ``methods`` use: ``{"fedetr": ..., "superpoint": ...}``."""
    from fedetr.nn.checkpoint import DEFAULT_WEIGHTS

    files = {"fedetr": DEFAULT_WEIGHTS if weights is None else weights, "superpoint": superpoint_weights}
    kinds = {_weights_kind(m) for m in methods} - {None}
    return {k: _file_digest(files[k]) for k in kinds if files[k] is not None}  # no file: run_method says so


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """SHA-256 over the names and contents of fedetr's own ``.py`` files, as installed.

    A stored benchmark run is reused only by the same code: between releases the version number
    stays the same while results change (the twelfth session's blank-frame fallback did).
    """
    import hashlib

    import fedetr

    root = Path(fedetr.__file__).parent
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(path.relative_to(root).as_posix().encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


def _run_stamp(method: str, spec, digests: dict[str, str]) -> dict:
    """What a stored benchmark run depends on: method, sequence (its cache name encodes the spec and
    the simulator version), the weights it ran with, and fedetr's version and code."""
    from fedetr import __version__

    return {"method": method, "sequence": spec.filename, "weights_sha256": digests.get(_weights_kind(method)),
            "fedetr": __version__, "code_sha256": code_digest()}


def _run_path(run_dir: Path, method: str, spec) -> Path:
    return Path(run_dir) / method / f"{Path(spec.filename).stem}.h5"


def _stored_run(run_dir: Path, method: str, spec, digests: dict[str, str]) -> tuple[Tracks, float] | None:
    """``(tracks, seconds)`` of a stored run of ``method`` on ``spec`` whose stamp matches, else None."""
    from fedetr.io.tracks import read_tracks

    path = _run_path(run_dir, method, spec)
    if not path.is_file():
        return None
    try:
        tracks = read_tracks(path)
    except FedetrError:
        return None  # a damaged file is run again
    stamp = dict(tracks.metadata.pop("benchmark_run", {}))
    seconds = stamp.pop("seconds", None)
    if stamp != _run_stamp(method, spec, digests) or seconds is None:
        return None
    return tracks, float(seconds)


def _fmt(v, spec=".2f"):
    return "–" if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v, spec)


def _gt_multiplier(interval_us: int) -> float:
    """The δt multiplier whose δt comes closest to 100 ms (the targets are stated at 100 ms)."""
    return min(DEFAULT_MULTIPLIERS, key=lambda m: abs(delta_ts_us(interval_us, (m,))[0] - 100_000))


def _gt_key(results: dict) -> str:
    """The δt (µs, as a key) closest to 100 ms among the evaluated ones."""
    return str(delta_ts_us(results["interval_us"], (_gt_multiplier(results["interval_us"]),))[0])


def table_rows(results: dict) -> tuple[list[str], list[list]]:
    """Table I as ``(header, rows)`` of raw values: one row per (condition, method)."""
    deltas = [str(d) for d in delta_ts_us(results["interval_us"])]
    g = _gt_key(results)
    header = ["condition", "method"] + [f"rpe_px_{d}" for d in deltas] + [f"rfm_{d}" for d in deltas] + \
        ["track_time_s", "degenerate", f"gt_median_px_{g}", f"gt_within_1px_{g}", f"gt_within_3px_{g}",
         f"gt_within_5px_{g}", "n_tracks", "n_tracks_longer_0.1s", "gt_fa", "gt_efa", "seconds"]
    rows = []
    for cond, by_m in results["conditions"].items():
        for m, r in by_m.items():
            gt = r.get("gt", {})
            pd = gt.get("per_delta_t", {}).get(g, {})
            within = pd.get("within_px", {})
            rows.append([cond, m] + [r["rpe_px"][d] for d in deltas] + [r["rfm"][d] for d in deltas] +
                        [r["track_time_s"], r["degenerate"], pd.get("median_px"), within.get("1"), within.get("3"),
                         within.get("5"), gt.get("n_tracks"), gt.get("n_tracks_longer"),
                         gt.get("feature_age", {}).get("fa"), gt.get("feature_age", {}).get("efa"), r["seconds"]])
    return header, rows


def markdown_table(results: dict) -> str:
    """Table I in Markdown: RPE px (RFM) per δt and Track Time, then the ground-truth columns at ~100 ms."""
    deltas = delta_ts_us(results["interval_us"])
    g = _gt_key(results)
    lines = ["| condition | method | " + " | ".join(f"δt {d / 1000:g} ms RPE (RFM)" for d in deltas) +
             f" | Track Time s | GT median px @{int(g) / 1000:g} ms | GT ≤3 px | tracks > 0.1 s | GT FA / EFA |",
             "|---|---|" + "---|" * (len(deltas) + 5)]
    for cond, by_m in results["conditions"].items():
        for m, r in by_m.items():
            cells = [f"{_fmt(r['rpe_px'][str(d)])} ({_fmt(r['rfm'][str(d)])})" for d in deltas]
            tt = _fmt(r["track_time_s"]) + (" (static)" if r["degenerate"] else "")
            gt = r.get("gt")
            if gt:
                pd = gt["per_delta_t"][g]
                w3 = pd["within_px"]["3"]
                fa = gt["feature_age"]
                gcells = [_fmt(pd["median_px"]), "–" if w3 is None else f"{100 * w3:.1f} %",
                          str(gt["n_tracks_longer"]), f"{_fmt(fa['fa'])} / {_fmt(fa['efa'])}"]
            else:
                gcells = ["–"] * 4
            lines.append(f"| {cond} | {m} | " + " | ".join(cells + [tt] + gcells) + " |")
    return "\n".join(lines) + "\n"


def plot_results(results: dict, path: Path) -> Path:
    """Bar charts per condition and method: GT median error, share within 3 px, tracks > 0.1 s."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    g = _gt_key(results)
    conds = list(results["conditions"])
    methods = results["methods"]
    at = f" @ δt {int(g) / 1000:g} ms"
    panels = [("GT median error (px)" + at, lambda gt: gt["per_delta_t"][g]["median_px"]),
              ("share of pairs within 3 px" + at, lambda gt: gt["per_delta_t"][g]["within_px"]["3"]),
              ("tracks longer than 0.1 s", lambda gt: gt["n_tracks_longer"])]
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 3.6), constrained_layout=True)
    width = 0.8 / max(len(methods), 1)
    for ax, (title, get) in zip(axes, panels):
        for i, m in enumerate(methods):
            vals = []
            for c in conds:
                gt = results["conditions"][c].get(m, {}).get("gt")
                v = get(gt) if gt else None
                vals.append(np.nan if v is None else v)
            ax.bar(np.arange(len(conds)) + i * width, vals, width, label=m)
        ax.set_xticks(np.arange(len(conds)) + 0.4 - width / 2, conds)
        ax.set_title(title, fontsize=9)
    axes[0].legend(fontsize=7)
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path


def sequences_csv(results: dict) -> str:
    """One CSV row per (sequence, method) of a benchmark: its wall time, track counts and ground-truth
    cells (:func:`_sequence_scores`), in run order; where the pooled medians of ``table.csv`` come from."""
    header = ["name", "condition", "method", "n_tracks", "n_tracks_longer_0.1s", "gt_delta_t_us", "gt_median_px",
              "gt_within_3px", "seconds"]
    return _csv_text(header, [[row.get(k) for k in header] for row in results["sequences"]])


def _csv_text(header: list[str], rows: list[list]) -> str:
    """CSV of ``header`` and ``rows``, None written as an empty cell."""
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(header)
    w.writerows([["" if v is None else v for v in r] for r in rows])
    return buf.getvalue()


def write_tables(results: dict, out_dir: str | Path) -> list[Path]:
    """Write ``table.md``, ``table.csv``, ``sequences.csv``, ``results.json`` and ``table.png`` into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    md = out / "table.md"
    with atomic_output(md) as tmp:
        tmp.write_text(markdown_table(results))
    cpath = out / "table.csv"
    with atomic_output(cpath) as tmp:
        tmp.write_text(_csv_text(*table_rows(results)))
    seq_path = out / "sequences.csv"
    with atomic_output(seq_path) as tmp:
        tmp.write_text(sequences_csv(results))
    jpath = out / "results.json"
    with atomic_output(jpath) as tmp:
        tmp.write_text(json.dumps(results, indent=1))
    return [md, cpath, seq_path, jpath, plot_results(results, out / "table.png")]


def check_weights(methods: Sequence[str], weights, *, superpoint_weights=None) -> None:
    """Fail early on a weights path that does not exist, or on ``superpoint`` without one.

    ``weights`` is the FE-DeTr checkpoint (None: the shipped default), ``superpoint_weights`` the
    user's SuperPoint ``.pth``, required when ``methods`` include ``superpoint``.
    """
    from fedetr.baselines.superpoint import NO_WEIGHTS

    chosen = [METHODS[m] for m in methods if m in METHODS]
    if weights is not None and any(m.needs_weights for m in chosen) and not Path(weights).is_file():
        raise FedetrError("no such weights file", weights)
    if any(m.user_weights for m in chosen):
        if superpoint_weights is None:
            raise ConfigError(NO_WEIGHTS)
        if not Path(superpoint_weights).is_file():
            raise FedetrError("no such weights file", superpoint_weights)
