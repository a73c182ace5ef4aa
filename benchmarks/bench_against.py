"""The fast model of this tree against an earlier commit's, interleaved step by step in one process.

    git worktree add /tmp/base <commit>      # or: git -C /tmp/base checkout <commit>
    .venv/bin/python benchmarks/bench_against.py /tmp/base [--size 260x346] [--pairs 15]

On a host whose speed drifts by 1.5x within minutes, separate runs of two trees compare the hours
they ran in as much as the code. Here the earlier tree's network modules (``fedetr/nn/model.py``,
``deform.py``, ``cpu_kernels.py``, loaded from its ``src`` under other module names, beside this
tree's package) get the same released weights and seeded inputs as this tree's, and the two fast
models step alternately: ``--pairs`` steps each, each from the same recurrent state, so that a slow
minute slows both. Prints the whole step's and each stage's median ms (stages as
``bench_network.py``'s), in how many pairs this tree was faster, and the largest difference of the
two trees' logits. The earlier tree must have the same module layout and parameter names (true
since the twenty-third session). 2 threads.
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import sys
import time
from pathlib import Path

import torch

import fedetr
from bench_network import CKPT, STAGES, StageTimer, _inputs

BASE_MODULES = ["cpu_kernels", "deform", "model"]  # in import order: each may import the ones before


def load_base_network(tree: Path):
    """The earlier tree's ``fedetr.nn.model`` module, its kernels imported from its own tree."""
    loaded = None
    for name in BASE_MODULES:
        source = (tree / "src" / "fedetr" / "nn" / f"{name}.py").read_text()
        for other in BASE_MODULES:  # its imports of its own kernels point at its own copies
            source = source.replace(f"from fedetr.nn.{other} import", f"from fedetr_base_{other} import")
        path = Path(__file__).resolve().parents[1] / ".bench_against" / f"fedetr_base_{name}.py"
        path.parent.mkdir(exist_ok=True)
        path.write_text(source)  # a file of its own: numba caches its kernels apart from this tree's
        spec = importlib.util.spec_from_file_location(f"fedetr_base_{name}", path)
        loaded = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = loaded
        spec.loader.exec_module(loaded)
    return loaded


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("base", type=Path, help="the earlier commit's work tree")
    parser.add_argument("--size", default="260x346", help="HxW")
    parser.add_argument("--pairs", type=int, default=15)
    parser.add_argument("--checkpoint", type=Path, default=CKPT)
    args = parser.parse_args()
    torch.set_num_threads(2)
    h, w = (int(v) for v in args.size.split("x"))
    ours = fedetr.load_model(args.checkpoint, fast=False)  # eval, unfused: its weights go to both
    base_model = load_base_network(args.base.resolve())
    theirs = base_model.FeDeTr(base_model.FeDeTrConfig(**ours.config.to_dict())).eval()
    theirs.load_state_dict(ours.state_dict())
    models = {"base": theirs.fuse(), "this tree": ours.fuse()}
    timers = {name: StageTimer(m, "cpu") for name, m in models.items()}
    frame, voxel = _inputs(h, w, "cpu")
    steps = {name: [] for name in models}
    with torch.inference_mode():
        state = {}
        for name, m in models.items():  # compile the kernels; the state both step from
            m(frame, voxel)
            state[name] = m.recurrent_state
        for timer in timers.values():
            for times in timer.times.values():
                times.clear()
        outputs = {}
        for _ in range(args.pairs):
            for name, m in models.items():
                m.recurrent_state = state[name]
                start = time.perf_counter()
                outputs[name] = m(frame, voxel)
                steps[name].append((time.perf_counter() - start) * 1e3)
    wins = sum(a < b for a, b in zip(steps["this tree"], steps["base"]))
    difference = (outputs["this tree"] - outputs["base"]).abs().max().item()
    print(f"{w}x{h}, 2 threads, {args.pairs} interleaved steps each; base {args.base}")
    print(f"whole step: base {statistics.median(steps['base']):.1f} ms, this tree "
          f"{statistics.median(steps['this tree']):.1f} ms (faster in {wins} of {args.pairs}); "
          f"largest logit difference {difference:.1e}")
    base_stages, our_stages = timers["base"].medians_ms(), timers["this tree"].medians_ms()
    print("| stage | base ms | this tree ms |")
    print("|---|---|---|")
    for stage in STAGES:  # a stage one tree does not run as a module (folded into another) shows "–"
        cells = [f"{stages[stage]:.1f}" if stage in stages else "–" for stages in (base_stages, our_stages)]
        print(f"| {stage} | {cells[0]} | {cells[1]} |")


if __name__ == "__main__":
    main()
