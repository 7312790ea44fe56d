"""WKV4 benchmarks: the C++ op against the per-token PyTorch reference and the chunked pure-PyTorch form.

    python -m pytest bench/bench_wkv4.py        # pytest-benchmark's table
    python bench/bench_wkv4.py                  # the same run, then the ratio table quoted in the README
    DRWKV_BENCH_THREADS=1 python bench/bench_wkv4.py    # everything on one intra-op thread

Forward (no autograd graph) and forward+backward (gradients of every input from a fixed random grad_y) at
the training shape (B=64, T=60, C=128) and the long shape (B=8, T=2048, C=512), plus the T=1 recurrent
inference step. Everything runs in one process, so the ratios compare implementations under the same load.
"""
from __future__ import annotations

import json
import os
import sys
import tempfile

import pytest
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # torch_wkv4 lives next to this file
from torch_wkv4 import wkv4_chunked  # noqa: E402

from drwkv import ops  # noqa: E402
from drwkv.ops import reference  # noqa: E402

# On a machine shared with other jobs, waking a second OpenMP thread can take milliseconds (it waits for a
# core), which swamps sub-millisecond parallel regions; a one-thread run shows the kernels' own speed.
if os.environ.get("DRWKV_BENCH_THREADS"):
    torch.set_num_threads(int(os.environ["DRWKV_BENCH_THREADS"]))

SHAPES = {"train": (64, 60, 128), "long": (8, 2048, 512)}
IMPLEMENTATIONS = {
    "cpp": ops.wkv4,
    "chunked": lambda k, v, w, u, state=None: wkv4_chunked(k, v, w, u, state=state, chunk=32),
    "reference": reference.wkv4,
}
# Rounds per benchmark: enough for a stable minimum where a round is cheap, few where it takes seconds.
ROUNDS = {"cpp": 20, "chunked": 3, "reference": 3}
LONG_ROUNDS = {"cpp": 5, "chunked": 1, "reference": 1}


def make_inputs(shape, requires_grad):
    B, T, C = shape
    gen = torch.Generator().manual_seed(0)
    k = torch.randn(B, T, C, generator=gen) * 2
    v, w, u = torch.randn(B, T, C, generator=gen), torch.randn(C, generator=gen), torch.randn(C, generator=gen)
    grad_y = torch.randn(B, T, C, generator=gen)
    return [t.requires_grad_(requires_grad) for t in (k, v, w, u)], grad_y


def test_chunked_form_matches_reference():
    """The competitor computes the same thing (values and gradients) before it is timed."""
    (k, v, w, u), grad_y = make_inputs((3, 70, 9), requires_grad=True)
    results = []
    for fn in (IMPLEMENTATIONS["chunked"], reference.wkv4, ops.wkv4):
        y, s = fn(k, v, w, u)
        results.append([y, s, *torch.autograd.grad(y, (k, v, w, u), grad_y)])
    for got_chunked, got_cpp, want in zip(results[0], results[2], results[1]):
        torch.testing.assert_close(got_chunked, want, rtol=1e-4, atol=1e-4)
        torch.testing.assert_close(got_cpp, want, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("impl", list(IMPLEMENTATIONS))
@pytest.mark.parametrize("shape_name", list(SHAPES))
@pytest.mark.parametrize("mode", ["forward", "forward+backward"])
def test_wkv4(benchmark, impl, shape_name, mode):
    fn = IMPLEMENTATIONS[impl]
    inputs, grad_y = make_inputs(SHAPES[shape_name], requires_grad=mode != "forward")
    benchmark.group = f"wkv4 {mode} {shape_name} {SHAPES[shape_name]}"
    benchmark.extra_info.update(impl=impl, shape=shape_name, mode=mode, threads=torch.get_num_threads())

    if mode == "forward":
        def run():
            with torch.no_grad():
                return fn(*inputs)
    else:
        def run():
            y, _ = fn(*inputs)
            return torch.autograd.grad(y, inputs, grad_y)

    rounds = (LONG_ROUNDS if shape_name == "long" else ROUNDS)[impl]
    benchmark.pedantic(run, rounds=rounds, iterations=1, warmup_rounds=1 if rounds > 1 else 0)


@pytest.mark.parametrize("impl", ["cpp", "reference"])
def test_wkv4_inference_step(benchmark, impl):
    """The recurrent step: B=1, T=1, C=128 under no_grad, state carried in and out."""
    (k, v, w, u), _ = make_inputs((1, 1, 128), requires_grad=False)
    state = ops.wkv4_initial_state(1, 128)
    fn = IMPLEMENTATIONS[impl]
    benchmark.group = "wkv4 inference step (1, 1, 128)"
    benchmark.extra_info.update(impl=impl, shape="step", mode="forward", threads=torch.get_num_threads())

    def run():
        with torch.no_grad():
            return fn(k, v, w, u, state=state)

    benchmark.pedantic(run, rounds=2000 if impl == "cpp" else 200, iterations=1, warmup_rounds=10)


def print_ratio_table(results_json: str) -> None:
    """Times as min / median over the rounds; ratios of the minima (the least-disturbed rounds)."""
    with open(results_json) as f:
        runs = json.load(f)["benchmarks"]
    stats = {(b["extra_info"]["shape"], b["extra_info"]["mode"], b["extra_info"]["impl"]): b["stats"] for b in runs}
    print(f"\nWKV4, {torch.get_num_threads()} threads, load average {os.getloadavg()[0]:.1f} at the end of the run")
    print("| shape | mode | C++ op | chunked PyTorch | per-token reference | ref / C++ | chunked / C++ |")
    print("|---|---|---|---|---|---|---|")

    def ms(s):
        return "-" if s is None else f"{s['min'] * 1e3:.3g} / {s['median'] * 1e3:.3g} ms"

    for shape in [*SHAPES, "step"]:
        for mode in ("forward", "forward+backward"):
            cpp = stats.get((shape, mode, "cpp"))
            if cpp is None:
                continue
            chunked, ref = stats.get((shape, mode, "chunked")), stats.get((shape, mode, "reference"))

            def ratio(s):
                return "-" if s is None else f"{s['min'] / cpp['min']:.1f}x"

            label = "B=1,T=1,C=128" if shape == "step" else "B={},T={},C={}".format(*SHAPES[shape])
            print(f"| {shape} {label} | {mode} | {ms(cpp)} | {ms(chunked)} | {ms(ref)} | {ratio(ref)} | {ratio(chunked)} |")


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        results_json = os.path.join(tmp, "wkv4.json")
        code = pytest.main([os.path.abspath(__file__), "-q", "-p", "no:cacheprovider", f"--benchmark-json={results_json}"])
        if code == 0:
            print_ratio_table(results_json)
    return int(code)


if __name__ == "__main__":
    sys.exit(main())
