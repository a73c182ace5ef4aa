"""FE-DeTr network speed: the faithful eager path against the fast path, with a per-stage profile.

Usage::

    .venv/bin/python benchmarks/bench_network.py [--sizes 260x346 180x240] [--threads 2] [--reps 5]

Faithful path: ``load_model(ckpt, fast=False)`` (torchvision ``deform_conv2d``, explicit attention,
nothing fused), i.e. the release's computation. Fast path: ``load_model(ckpt, fast=True)``. Both use
the released weights and run one recurrent step per "interval" on random inputs (frame in [0, 1],
a sparse {-1, 0, 1} voxel grid), state carried over as in streaming. Times are wall-clock medians
of ``--reps`` steps after one warm-up step; the two paths alternate so that a load change on a
shared machine hits both. Each path's median minor page faults per step are printed beside its
times (a step that allocates fresh memory faults it in page by page). The per-stage profile times each sub-module with forward hooks
(medians, ms). Prints the load average before and after, since other processes share the CPU.

``--conv-rates`` also times every convolution of the fast model (its compiled output tail and
offsets conv off, so that those convolutions run in torch) with forward hooks and prints each one's GFLOP/s, slowest
first: which layers run far below the dense-convolution rate.

``--batch B`` steps B streams together (B recordings in one batch): the table then gives ms per
step and the fast path's intervals/s (B per step). ``--no-profile`` drops the per-stage timer, whose
synchronisations would serialise a GPU step: for throughput on a GPU.

Optional rows: ``--compile`` (``torch.compile`` of the fast model; its deformable convs then use
the grid-sample gather; two warm-up steps, since the first state change recompiles) and
``--onnx`` (the graph of ``fedetr export`` for each size, run by ONNX Runtime on ``--threads``
threads; needs ``fedetr[onnx]``). Neither has a per-stage profile.

Roofline: every run also counts the multiply-adds of one interval of the fast (fused) model at
each size (convolutions and linears by forward hooks; the deformable convs' kernel and bilinear
taps; the attention's scores and weighted sums; exponentials, norms and activations not counted; nor
the zero channels that pad the fused propagation chain to 16),
per stage and in total, times a 2048x2048 float32 matmul and a dense 3x3 64->64 convolution on the
same threads, and prints the time those multiply-adds take at the faster of the two rates: about
the floor of an exact float32 implementation on this machine. (Until the twenty-sixth session only
the matmul was timed; on the Zen 5 VM MKL's matmul runs at 160 GFLOP/s and oneDNN's dense
convolutions at about 400, so that "floor" was 2.5x too high.)
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import tempfile
import time
from pathlib import Path

import fedetr  # noqa: F401  (first: sets the OpenMP wait policy before torch starts)
import torch

from fedetr.nn.checkpoint import load_model
from fedetr.nn.model import DeformConvNormAct, FusionFeatureExtractor, MotionExtractor, SpatialReductionAttention

CKPT = Path(__file__).resolve().parents[1].parent / "shared" / "weights" / "fedetr_official.ckpt"
FUSED_CONVS = {MotionExtractor: ("scaled_conv", "output"), FusionFeatureExtractor: ("composed_mix", "merge")}
"""Modules whose fused path runs a conv's weights through ``F.conv2d`` (per sample) past that conv's
hook: module type -> (the flag of that path, the conv): the motion conv with the channel weights
folded in, the fusion's composed merge."""
STAGES = ["frame_encoder", "event_encoder", "fusion", "fusion.transformer", "fusion.transformer.attn",
          "head.recurrent", "head.static", "head.motion", "head.offsets", "head.propagation", "head.se",
          "head.output"]


def _inputs(h: int, w: int, device: str, seed: int = 0, batch: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    frame = torch.rand(batch, 1, h, w, generator=g)
    voxel = ((torch.rand(batch, 10, h, w, generator=g) < 0.05).float()
             * (torch.randint(0, 2, (batch, 10, h, w), generator=g) * 2 - 1))
    return frame.to(device), voxel.to(device)


class StageTimer:
    """Wall time per named sub-module call, via forward hooks (propagation: the 9 steps together)."""

    def __init__(self, model: torch.nn.Module, device: str):
        self.times: dict[str, list[float]] = {s: [] for s in STAGES}
        self.sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
        for name in STAGES:
            mods = list(model.get_submodule(name)) if name == "head.propagation" else [model.get_submodule(name)]
            for i, mod in enumerate(mods):
                mod.register_forward_pre_hook(self._start(name, i == 0))
                mod.register_forward_hook(self._stop(name, i == len(mods) - 1))
        self._t0: dict[str, float] = {}

    def _start(self, name, first):
        def hook(*_):
            if first:
                self.sync()
                self._t0[name] = time.perf_counter()
        return hook

    def _stop(self, name, last):
        def hook(*_):
            if last:
                self.sync()
                self.times[name].append(time.perf_counter() - self._t0[name])
        return hook

    def medians_ms(self) -> dict[str, float]:
        return {k: 1000 * statistics.median(v) for k, v in self.times.items() if v}


def _cell(profile: dict[str, float], stage: str) -> str:
    """A stage's median ms in a 10-wide column; "–" where the model does not run it as a module (the
    fast path's SE: its means come from the deformable kernel, its two small layers inside the head)."""
    return f"{profile[stage]:10.1f}" if stage in profile else f"{'–':>10s}"


def conv_rates(model: torch.nn.Module, frame: torch.Tensor, voxel: torch.Tensor, reps: int, sync) -> list[tuple]:
    """``(name, shape, median ms, GFLOP/s)`` of every ``Conv2d`` call of ``reps`` steps of ``model``
    (forward hooks; the multiply-adds of the conv as it runs, padded channels included), slowest first."""
    times: dict[str, list[float]] = {}
    work: dict[str, tuple[str, int]] = {}
    starts: dict[str, float] = {}

    def start(name):
        def hook(*_):
            sync()
            starts[name] = time.perf_counter()
        return hook

    def stop(name):
        def hook(mod, inputs, out):
            sync()
            times.setdefault(name, []).append(time.perf_counter() - starts[name])
            work[name] = (f"{mod.in_channels}->{mod.out_channels} {mod.kernel_size[0]}x{mod.kernel_size[1]}"
                          f" g{mod.groups}", out.numel() * mod.weight[0].numel())
        return hook

    hooks = []
    for name, mod in model.named_modules():
        if isinstance(mod, torch.nn.Conv2d):
            hooks += [mod.register_forward_pre_hook(start(name)), mod.register_forward_hook(stop(name))]
    model.reset_state()
    with torch.inference_mode():
        for _ in range(reps + 1):
            model(frame, voxel)
    for hook in hooks:
        hook.remove()
    model.reset_state()
    rows = [(name, work[name][0], 1000 * statistics.median(v[1:]), 2 * work[name][1] / statistics.median(v[1:]) / 1e9)
            for name, v in times.items()]
    return sorted(rows, key=lambda row: -row[2])


class CompiledPath:
    """``torch.compile`` of a fast model, with the model's ``reset_state``."""

    warmups = 2

    def __init__(self, model):
        self.model, self.compiled = model, torch.compile(model, dynamic=False)

    def reset_state(self):
        self.model.reset_state()

    def __call__(self, frame, voxel):
        return self.compiled(frame, voxel)


class OnnxPath:
    """The exported step graph of one size in ONNX Runtime, called like the model."""

    warmups = 1

    def __init__(self, checkpoint: Path, h: int, w: int, threads: int, folder: Path):
        from fedetr.nn.export import OnnxStep, export_onnx

        self.step = OnnxStep(export_onnx(load_model(checkpoint), folder / f"fedetr_{h}x{w}.onnx", h, w), threads)

    def reset_state(self):
        self.step.reset_state()

    def __call__(self, frame, voxel):
        return self.step.step(frame.numpy(), voxel.numpy())


def count_macs(model: torch.nn.Module, frame: torch.Tensor, voxel: torch.Tensor) -> tuple[dict, dict]:
    """Multiply-adds of one forward of ``model`` (see the module docstring): by kind, and by stage
    of :data:`STAGES` (nested stages count in each)."""
    by_kind = {"conv/linear": 0, "deformable": 0, "attention": 0}
    by_stage = dict.fromkeys(STAGES, 0)

    def live(weight: torch.Tensor, dim: int) -> int:
        """Channels along ``dim`` (0: out, 1: in) with a nonzero weight: the zero channels that pad
        the fused model's propagation chain to 16 are not the network's work."""
        return int((weight.abs().sum(dim=[d for d in range(weight.ndim) if d != dim]) > 0).sum())

    def macs_of(mod, inputs, out) -> tuple[str, int]:
        if isinstance(mod, DeformConvNormAct):  # kernel over 9 taps x C, plus 4 bilinear corners per sample
            pixels, taps = out[:, 0].numel(), mod.weight[0, 0].numel()
            c_out, c_in = live(mod.weight, 0), live(mod.weight, 1)
            return "deformable", pixels * taps * c_in * (c_out + 4)
        if isinstance(mod, SpatialReductionAttention):  # q.k and sum of v per query-key pair (its convs: below)
            b, c, h, w = inputs[0].shape
            return "attention", 2 * b * c * h * w * (h // mod.reduce.stride[0]) * (w // mod.reduce.stride[1])
        if isinstance(mod, torch.nn.Conv2d):
            return "conv/linear", out[:, 0].numel() * live(mod.weight, 0) * mod.weight[0].numel()
        if type(mod) in FUSED_CONVS:  # its conv's own hook never fires on the fused path
            flag, conv_name = FUSED_CONVS[type(mod)]
            conv = getattr(mod, conv_name)
            return "conv/linear", (out[:, 0].numel() * live(conv.weight, 0) * conv.weight[0].numel()
                                   if getattr(mod, flag) and min(out.shape[2:]) >= 3 else 0)
        return "conv/linear", out.numel() * mod.in_features

    def hook_for(name):
        stages = [s for s in STAGES if name == s or name.startswith(s + ".")]

        def hook(mod, inputs, out):
            kind, n = macs_of(mod, inputs, out)
            by_kind[kind] += n
            for s in stages:
                by_stage[s] += n
        return hook

    counted = (torch.nn.Conv2d, torch.nn.Linear, DeformConvNormAct, SpatialReductionAttention, MotionExtractor,
               FusionFeatureExtractor)
    hooks = [mod.register_forward_hook(hook_for(name)) for name, mod in model.named_modules()
             if isinstance(mod, counted)]
    with torch.inference_mode():
        model(frame, voxel)
    for hook in hooks:
        hook.remove()
    return by_kind, by_stage


def matmul_gflops(device: str, n: int = 2048, reps: int = 10) -> float:
    """float32 ``n x n`` matmul rate (GFLOP/s, 2 per multiply-add) on the current threads."""
    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
    a, b = torch.randn(n, n, device=device), torch.randn(n, n, device=device)
    for _ in range(3):
        a @ b
    sync()
    t = time.perf_counter()
    for _ in range(reps):
        a @ b
    sync()
    return 2 * n ** 3 * reps / (time.perf_counter() - t) / 1e9


def conv_gflops(device: str, size: int = 256, channels: int = 64, reps: int = 5) -> float:
    """float32 rate (GFLOP/s) of a dense 3x3 ``channels -> channels`` convolution, channels-last,
    ``size x size`` pixels, on the current threads: oneDNN's convolutions can run well above MKL's
    matmul (on the Zen 5 VM 367 - 431 against 160 - 167 GFLOP/s)."""
    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
    x = torch.randn(1, channels, size, size, device=device).contiguous(memory_format=torch.channels_last)
    w = torch.randn(channels, channels, 3, 3, device=device).contiguous(memory_format=torch.channels_last)
    for _ in range(2):
        torch.nn.functional.conv2d(x, w, padding=1)
    sync()
    t = time.perf_counter()
    for _ in range(reps):
        torch.nn.functional.conv2d(x, w, padding=1)
    sync()
    return 2 * channels * channels * 9 * size * size * reps / (time.perf_counter() - t) / 1e9


def _step(model, frame, voxel, sync) -> tuple[float, int]:
    """Wall time (ms) and minor page faults of this process (all threads) of one step."""
    sync()
    faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    t = time.perf_counter()
    model(frame, voxel)
    sync()
    return 1000 * (time.perf_counter() - t), resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", type=Path, default=CKPT)
    ap.add_argument("--sizes", nargs="+", default=["260x346", "180x240"], help="HxW")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--no-faithful", action="store_true", help="time the fast path only")
    ap.add_argument("--compile", action="store_true", help="also time torch.compile of the fast path")
    ap.add_argument("--onnx", action="store_true", help="also time the exported graph in ONNX Runtime (CPU)")
    ap.add_argument("--batch", type=int, default=1,
                    help="streams stepped together (a batch of B recordings): intervals/s = B / step time")
    ap.add_argument("--conv-rates", action="store_true",
                    help="also time every convolution of the fast model (its compiled output tail off) with its GFLOP/s")
    ap.add_argument("--no-profile", action="store_true",
                    help="no per-stage timer (its synchronisations serialise a GPU step)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    sync = torch.cuda.synchronize if args.device.startswith("cuda") else (lambda: None)
    print(f"torch {torch.__version__}, {args.threads} threads, device {args.device}, "
          f"load average before {os.getloadavg()}")
    paths = {"fast": load_model(args.checkpoint, fast=True, device=args.device)}
    if not args.no_faithful:
        paths["faithful"] = load_model(args.checkpoint, fast=False, device=args.device)
    timers = {} if args.no_profile else {name: StageTimer(m, args.device) for name, m in paths.items()}
    if args.compile:
        paths["compiled"] = CompiledPath(load_model(args.checkpoint, fast=True, device=args.device))
    counter = load_model(args.checkpoint, fast=True, device=args.device)  # the fewest multiply-adds
    # the compiled kernels that replace convolutions bypass their hooks; the torch layers do the same work
    counter.head.output.compiled_tail = False
    counter.head.offsets.compiled_conv = False
    counter.fusion.transformer.ffn.compiled = False
    counter.event_encoder.compiled_bottleneck = False
    matmul_rate, conv_rate = matmul_gflops(args.device), conv_gflops(args.device)
    gflops = max(matmul_rate, conv_rate)  # the roofline's rate: the faster of the two
    print(f"float32 2048x2048 matmul: {matmul_rate:.0f} GFLOP/s, dense 3x3 64->64 convolution (256x256, "
          f"channels-last): {conv_rate:.0f} GFLOP/s on {args.threads} threads")
    rows = []
    folder = Path(tempfile.mkdtemp(prefix="fedetr-bench-"))
    for size in args.sizes:
        h, w = (int(v) for v in size.split("x"))
        if args.onnx:
            paths["onnx"] = OnnxPath(args.checkpoint, h, w, args.threads, folder)
        frame, voxel = _inputs(h, w, args.device, batch=args.batch)
        times = {name: [] for name in paths}
        faults = {name: [] for name in paths}
        with torch.inference_mode():
            for name, m in paths.items():
                m.reset_state()
                for _ in range(getattr(m, "warmups", 1)):  # and numba compilation on a cold cache
                    m(frame, voxel)
                if name in timers:
                    for t in timers[name].times.values():
                        t.clear()
            for _ in range(args.reps):
                for name, m in paths.items():
                    ms, n_faults = _step(m, frame, voxel, sync)
                    times[name].append(ms)
                    faults[name].append(n_faults)
        med = {name: statistics.median(v) for name, v in times.items()}
        rows.append((size, med))
        print(f"\n{w}x{h}: " + ", ".join(f"{n} {med[n]:.0f} ms (runs {[round(x) for x in times[n]]})" for n in med))
        print("  minor page faults per step (median): "
              + ", ".join(f"{n} {statistics.median(v):.0f}" for n, v in faults.items()))
        if "faithful" in med:
            print("  speed-up over faithful: " + ", ".join(f"{n} {med['faithful'] / med[n]:.1f}x" for n in med
                                                         if n != "faithful"))
        profiles = {name: timer.medians_ms() for name, timer in timers.items()}
        print(f"  {'stage (median ms)':26s}" + "".join(f"{n:>10s}" for n in profiles))
        for stage in STAGES:
            print(f"  {stage:26s}" + "".join(_cell(p, stage) for p in profiles.values()))
        macs, stage_macs = count_macs(counter, frame, voxel)
        counter.reset_state()
        total = sum(macs.values())
        floor_ms = 1000 * 2 * total / (gflops * 1e9)
        print(f"  roofline: {total / 1e9:.2f} GMAC per {'interval' if args.batch == 1 else 'step'} ("
              + ", ".join(f"{k} {v / 1e9:.2f}" for k, v in macs.items())
              + f"); at {gflops:.0f} GFLOP/s at least {floor_ms:.0f} ms; "
              f"fast path {med['fast']:.0f} ms = {2 * total / (med['fast'] / 1000) / 1e9:.0f} GFLOP/s")
        print(f"  {'stage':26s}{'GMAC':>8s}{'floor ms':>10s}{'fast ms':>10s}")
        for stage in STAGES:
            print(f"  {stage:26s}{stage_macs[stage] / 1e9:8.2f}{2e3 * stage_macs[stage] / (gflops * 1e9):10.1f}"
                  f"{_cell(profiles.get('fast', {}), stage)}")
        if args.conv_rates:
            print(f"  {'convolution (fast model, median ms)':44s}{'shape':>22s}{'ms':>8s}{'GFLOP/s':>9s}")
            for name, shape, ms, rate in conv_rates(counter, frame, voxel, args.reps, sync):
                print(f"  {name:44s}{shape:>22s}{ms:8.2f}{rate:9.0f}")
    print(f"\nload average after {os.getloadavg()}; peak resident memory "
          f"{resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20:.2f} GiB")
    step = "ms/interval" if args.batch == 1 else f"ms/step of {args.batch}"
    print("\n| size (WxH) | " + " | ".join(f"{n} {step}" for n in paths) + " | fast intervals/s |")
    print("|---|" + "---|" * (len(paths) + 1))
    for size, med in rows:
        h, w = size.split("x")
        cells = [f"{med[n]:.0f}" + (f" ({med['faithful'] / med[n]:.1f}x)" if "faithful" in med and n != "faithful" else "")
                 for n in paths]
        print(f"| {w}x{h} | " + " | ".join(cells) + f" | {1000 * args.batch / med['fast']:.1f} |")


if __name__ == "__main__":
    main()
