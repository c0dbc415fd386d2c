"""An upper bound on how fast BC-RNN's LSTM (or BC's MLP) could train on this CPU: its FLOPs over the peak GEMM rate.

    python benchmarks/lstm_roofline.py [--threads 2] [--input-dim 19] [--robomimic-steps-per-s X]
    python benchmarks/lstm_roofline.py --model bc [--robomimic-steps-per-s X]   # MLP 1024 x 1024, GMM 5

BC-RNN's trunk (the paper's low-dim preset: LSTM 2 x 400, T = 10, batch 100) is nearly all
matrix products. Per layer, in the cheapest arrangement there is: the input projection of all
B*T rows in one product; T recurrent products of B rows, forward and again backward (each step
needs the one before); the weight gradients summed over T in one product each; the input
gradient of all B*T rows in one product (none for the first layer, whose input needs none).
`--model bc` does the same for BC's policy (input -> 1024 -> 1024 -> the GMM head's 75 outputs,
batch 100). The script

1. prints the CPU (`model name` in /proc/cpuinfo) and whether it has the `avx512_bf16` and
   `amx_bf16` flags (without them bf16 products are emulated and slow; the bf16 figures are
   printed anyway);
2. counts the model's FLOPs per gradient step (the products, forward + backward);
3. measures this CPU's peak GEMM rate: large square products through `torch.matmul` (MKL for
   fp32) and through oneDNN's linear (torch's other CPU GEMM; in one test on an AMD EPYC it ran fp32
   about twice as fast as MKL), sides 1024, 2048 and 3072 by default (`--peak-sizes`), at the same
   thread count, in fp32 and in bf16 (`torch.bfloat16` tensors), each size for `--peak-seconds`;
   the fastest single product is the peak (many short tries: on a shared machine some run alone);
4. for information only, not a bound: times each product at its own shape in fp32 (their sum is
   what torch's GEMM does at exactly these shapes; robomimic once trained faster than that sum, so
   it is no floor on the time), and the network itself (`nn.LSTM`, or the MLP) forward + backward
   at the same shape, in fp32 and under bf16 autocast (for BC also with demolearn's
   `models.linear.Linear`, whose fp32 products run on oneDNN);
5. with `--measured NAME_fp32=X,NAME_bf16=Y` (what `peer/compare_robomimic.py --roofline` passes),
   prints each measured steps/s beside its precision's bound, raising the bound to any figure
   above it (with a warning), so the bound printed is never below a measurement;
6. prints, per precision, the peak GFLOP/s, the model's GFLOP per step and the bound
   `peak rate / FLOPs per step` in steps/s, and, given robomimic's measured steps/s, the
   largest ratio any implementation of the same model could reach over robomimic at that
   precision's bound: `bound / robomimic`.

Why it is an upper bound: every implementation of the model has to do at least these FLOPs per
step (the count leaves out everything but the trunk's products: the encoder, the GMM head's
arithmetic, Adam and sampling only add time), and no product runs faster than the CPU's peak GEMM
rate, which large square products reach (small or skinny ones, like the LSTM's recurrent
products, run slower). So `peak rate x (1 / FLOPs per step)` is an upper bound on steps/s: no
implementation, robomimic's included, can measure above it. Two caveats keep it honest:

- the peak is measured, not the datasheet's: a GEMM library faster than torch's on this CPU, or a
  quieter machine, would raise it. If any product or the network in step 4 runs faster than the
  square products did (a busy machine), the script warns and uses that faster rate as the peak, so
  the bound is never below what this script measured. If robomimic's steps/s is above the fp32
  bound, it warns too: rerun on a quiet machine.
- it bounds the trunk alone; the rest of a step can only lower the reachable steps/s, so the
  ratio over robomimic is the most any implementation could reach, not what one will.

Last line: `roofline: model=M threads=T fp32_peak_gflops=.. bf16_peak_gflops=.. gflop_per_step=..
fp32_bound_steps_per_s=.. bf16_bound_steps_per_s=.. [fp32_max_ratio=.. bf16_max_ratio=..]`.
"""

from __future__ import annotations

import argparse
import itertools
import time
from collections.abc import Callable
from pathlib import Path

import torch
from torch import nn

PRECISIONS = {"fp32": torch.float32, "bf16": torch.bfloat16}


def _time(fn: Callable[[], object], repeats: int) -> float:
    """Mean seconds per call, after 3 warm-up calls."""
    for _ in range(3):
        fn()
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats


def cpu_facts() -> tuple[str, dict[str, bool]]:
    """The CPU's model name and whether it has the bf16 flags (from /proc/cpuinfo)."""
    name, flags = "unknown", set()
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        text = ""
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() == "model name" and name == "unknown":
            name = value.strip()
        elif key.strip() == "flags" and not flags:
            flags = set(value.split())
    return name, {f: f in flags for f in ("avx512_bf16", "amx_bf16")}


def square_products(n: int, dtype: torch.dtype) -> dict[str, Callable[[], object]]:
    """One n x n x n product through each GEMM torch has on a CPU: `torch.matmul` (MKL for fp32) and
    oneDNN's linear, where this build has it."""
    a, b = torch.randn(n, n).to(dtype), torch.randn(n, n).to(dtype)
    out = torch.empty(n, n, dtype=dtype)
    paths: dict[str, Callable[[], object]] = {"torch.matmul": lambda: torch.matmul(a, b, out=out)}
    try:
        am, bm = a.to_mkldnn(), b.to_mkldnn()
        torch._C._nn.mkldnn_linear(am, bm, None)
        paths["oneDNN linear"] = lambda: torch._C._nn.mkldnn_linear(am, bm, None)
    except (RuntimeError, AttributeError):  # a build without oneDNN, or no oneDNN kernel for dtype
        pass
    return paths


def peak_gflops(sizes: list[int], dtype: torch.dtype, min_repeats: int, seconds: float) -> tuple[float, str]:
    """This CPU's peak GEMM rate in `dtype` (GFLOP/s) and what reached it: the fastest single
    n x n x n product over `sizes` and GEMM paths, timing each for `seconds` (at least `min_repeats`
    products, unless they take over 4 x `seconds`: emulated bf16 is slow). Many short tries, not one
    long mean: on a shared machine some products run while nothing else does."""
    best_rate, best_what = 0.0, "nothing"
    for n in sizes:
        for path, product in square_products(n, dtype).items():
            product()  # warm-up: packing buffers, thread pool
            t_size, done = time.perf_counter(), 0
            while (
                done == 0
                or time.perf_counter() - t_size < seconds
                or (done < min_repeats and time.perf_counter() - t_size < 4 * seconds)
            ):
                t0 = time.perf_counter()
                product()
                rate = 2.0 * n**3 / (time.perf_counter() - t0) / 1e9
                if rate > best_rate:
                    best_rate, best_what = rate, f"{n}^3 by {path}"
                done += 1
    return best_rate, best_what


def gemm_seconds(rows: int, k: int, n: int, repeats: int) -> float:
    a, b = torch.randn(rows, k), torch.randn(k, n)
    return _time(lambda: a @ b, repeats)


def model_products(args: argparse.Namespace) -> tuple[list[tuple[str, int, int, int, int]], nn.Module, torch.Tensor]:
    """Every matrix product of one gradient step as (what, M, K, N, count): (M x K) @ (K x N), count
    times; and the network with an input batch, to time its forward + backward."""
    b, t, h, g = args.batch, args.seq, args.hidden, 4 * args.hidden
    shapes: list[tuple[str, int, int, int, int]] = []
    if args.model == "bc_rnn":
        bt = b * t
        for layer in range(args.layers):
            k_in = args.input_dim if layer == 0 else h
            shapes += [
                (f"L{layer} fwd input proj", bt, k_in, g, 1),  # all T steps' inputs in one product
                (f"L{layer} fwd recurrent", b, h, g, t),  # sequential: h_t needs h_(t-1)
                (f"L{layer} bwd recurrent dh", b, g, h, t),  # sequential too
                (f"L{layer} bwd dW_hh", g, bt, h, 1),  # summed over T: one product
                (f"L{layer} bwd dW_ih", g, bt, k_in, 1),
            ]
            if layer > 0:  # the first layer's input needs no gradient
                shapes.append((f"L{layer} bwd d input", bt, g, k_in, 1))
        net: nn.Module = nn.LSTM(args.input_dim, h, args.layers, batch_first=True)
        return shapes, net, torch.randn(b, t, args.input_dim)
    widths = [args.input_dim, 1024, 1024, 75]  # GMM head: 5 modes x (7 means + 7 stds) + 5 logits
    for i, (k, n) in enumerate(itertools.pairwise(widths)):
        shapes += [(f"linear {i} fwd", b, k, n, 1), (f"linear {i} bwd dW", n, b, k, 1)]
        if i > 0:
            shapes.append((f"linear {i} bwd d input", b, n, k, 1))
    layers: list[nn.Module] = []
    for k, n in itertools.pairwise(widths):
        layers += [nn.Linear(k, n), nn.ReLU()]
    return shapes, nn.Sequential(*layers[:-1]), torch.randn(b, args.input_dim)


def net_seconds(net: nn.Module, x: torch.Tensor, repeats: int, bf16: bool) -> float | None:
    """The network's forward + backward (seconds), fp32 or under bf16 autocast; None if it cannot run."""

    def step() -> None:
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            out = net(x)
        out = out[0] if isinstance(out, tuple) else out
        out.float().pow(2).mean().backward()

    try:
        return _time(step, repeats)
    except RuntimeError as exc:  # e.g. oneDNN has no bf16 LSTM on CPUs without native bf16
        print(f"  (the network under bf16 autocast did not run: {str(exc).splitlines()[0]})")
        return None


Shapes = list[tuple[str, int, int, int, int]]


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", choices=["bc_rnn", "bc"], default="bc_rnn")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=100)
    ap.add_argument("--seq", type=int, default=10)
    ap.add_argument("--hidden", type=int, default=400)
    ap.add_argument("--layers", type=int, default=2)
    ap.add_argument(
        "--input-dim", type=int, default=19, help="Lift low-dim: eef pos 3 + quat 4 + gripper 2 + object 10"
    )
    ap.add_argument("--repeats", type=int, default=30, help="timed repeats of each per-shape product and the network")
    ap.add_argument(
        "--peak-sizes",
        default="1024,2048,3072",
        help="sides of the square products that measure the peak (comma-separated; the fastest is kept)",
    )
    ap.add_argument(
        "--peak-repeats", type=int, default=3, help="timed square products per size and precision, at least"
    )
    ap.add_argument(
        "--peak-seconds",
        type=float,
        default=1.5,
        help="time square products of each size and precision for this long (after --peak-repeats)",
    )
    ap.add_argument(
        "--measured",
        default="",
        help="measured steps/s of implementations of the same model, printed beside the bound of their "
        "precision: NAME_fp32=X,NAME_bf16=Y (a name ending in _bf16 is held to the bf16 bound, any other "
        "to the fp32 one); a figure above its bound raises that bound to it, with a warning",
    )
    ap.add_argument(
        "--robomimic-steps-per-s",
        type=float,
        default=None,
        help="robomimic's steps/s of the same model at the precision compared, measured in this session "
        "(compare_robomimic.py)",
    )
    return ap


def _peaks(args: argparse.Namespace, flags: dict[str, bool]) -> dict[str, float]:
    """The peak GEMM rate of each precision (GFLOP/s), printed."""
    sizes = [int(v) for v in args.peak_sizes.split(",")]
    peaks = {}
    for name, dtype in PRECISIONS.items():
        peaks[name], what = peak_gflops(sizes, dtype, args.peak_repeats, args.peak_seconds)
        note = "" if name == "fp32" or any(flags.values()) else " (no avx512_bf16 / amx_bf16: emulated, slow)"
        print(
            f"peak GEMM {name}: {peaks[name]:.1f} GFLOP/s (the fastest square product of sides {args.peak_sizes}: "
            f"{what}){note}"
        )
    return peaks


def _products_and_network(
    args: argparse.Namespace, shapes: Shapes, net: nn.Module, x: torch.Tensor, flops: float, peaks: dict[str, float]
) -> dict[str, float]:
    """Each product at its own shape and the network itself, timed and printed; the fastest rate of each precision."""
    print("for information, not a bound: each product at its own shape (fp32), and the network itself")
    per_shape, fastest = 0.0, {name: 0.0 for name in PRECISIONS}
    for name, m, k, n, count in shapes:
        sec = gemm_seconds(m, k, n, args.repeats)
        per_shape += sec * count
        fastest["fp32"] = max(fastest["fp32"], 2 * m * k * n / sec / 1e9)
        print(
            f"  {name:22s} ({m} x {k}) @ ({k} x {n}) x{count}: {sec * 1e3:.3f} ms each, "
            f"{2 * m * k * n / sec / 1e9:.0f} GFLOP/s"
        )
    print(
        f"  sum of the products at their own shapes: {per_shape * 1e3:.1f} ms ({1 / per_shape:.2f} steps/s; "
        "not a bound: robomimic has run faster than it)"
    )
    for name in PRECISIONS:
        sec = net_seconds(net, x, args.repeats, bf16=name == "bf16")
        if sec is not None:
            rate = flops / sec / 1e9
            fastest[name] = max(fastest[name], rate)
            print(
                f"  the network's forward + backward, {name}: {sec * 1e3:.1f} ms ({1 / sec:.2f} steps/s, "
                f"{rate:.0f} GFLOP/s, {rate / peaks[name]:.0%} of the {name} peak)"
            )
    if args.model == "bc":  # demolearn's layers: the same MLP with its fp32 products on oneDNN
        from demolearn.models.linear import Linear

        ours = nn.Sequential(*[Linear(m.in_features, m.out_features) if isinstance(m, nn.Linear) else m for m in net])
        sec = net_seconds(ours, x, args.repeats, bf16=False)
        if sec is not None:
            rate = flops / sec / 1e9
            fastest["fp32"] = max(fastest["fp32"], rate)
            print(
                f"  the network with demolearn's Linear (oneDNN), fp32: {sec * 1e3:.1f} ms ({1 / sec:.2f} steps/s, "
                f"{rate:.0f} GFLOP/s, {rate / peaks['fp32']:.0%} of the fp32 peak)"
            )
    return fastest


def _measured(args: argparse.Namespace, peaks: dict[str, float], gflop: float) -> dict[str, tuple[str, float]]:
    """`--measured`'s figures by name: (precision, steps/s); a figure above its bound raises `peaks` to it."""
    measured: dict[str, tuple[str, float]] = {}
    for item in (v.strip() for v in args.measured.split(",") if v.strip()):
        label, _, value = item.partition("=")
        measured[label] = ("bf16" if label.endswith("_bf16") else "fp32", float(value))
    for label, (name, sps) in measured.items():  # a bound below a measured step rate is no bound
        if sps * gflop > peaks[name]:
            print(
                f"warning: {label} measured {sps:.2f} steps/s, above the {name} bound {peaks[name] / gflop:.2f} "
                f"(peak measured too low: a busy machine?); the bound below is raised to it"
            )
            peaks[name] = sps * gflop
    return measured


def _bounds(
    args: argparse.Namespace, peaks: dict[str, float], gflop: float, measured: dict[str, tuple[str, float]]
) -> None:
    """The upper bound of each precision beside the measured figures, and the `roofline:` line."""
    bounds = {name: peak / gflop for name, peak in peaks.items()}
    for label, (name, sps) in measured.items():
        print(
            f"measured {label}: {sps:.2f} steps/s beside the {name} bound {bounds[name]:.2f} "
            f"({sps / bounds[name]:.0%} of it)"
        )
    for name, bound in bounds.items():
        line = f"upper bound {name}: peak {peaks[name]:.1f} GFLOP/s / {gflop:.3f} GFLOP per step = {bound:.2f} steps/s"
        if args.robomimic_steps_per_s:
            line += (
                f"; at most {bound / args.robomimic_steps_per_s:.2f}x robomimic's "
                f"{args.robomimic_steps_per_s:g} steps/s"
            )
        print(line)
    if args.robomimic_steps_per_s and args.robomimic_steps_per_s > bounds["fp32"]:
        print(
            "warning: robomimic's steps/s is above the fp32 bound, so the peak was measured too low "
            "(a busy machine?); rerun on a quiet one"
        )

    line = (
        f"roofline: model={args.model} threads={args.threads} fp32_peak_gflops={peaks['fp32']:.1f} "
        f"bf16_peak_gflops={peaks['bf16']:.1f} gflop_per_step={gflop:.3f} "
        f"fp32_bound_steps_per_s={bounds['fp32']:.2f} bf16_bound_steps_per_s={bounds['bf16']:.2f}"
    )
    if args.robomimic_steps_per_s:
        line += (
            f" fp32_max_ratio={bounds['fp32'] / args.robomimic_steps_per_s:.2f}"
            f" bf16_max_ratio={bounds['bf16'] / args.robomimic_steps_per_s:.2f}"
        )
    print(line)


def main() -> None:
    args = _parser().parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    cpu, flags = cpu_facts()
    print(
        f"cpu: {cpu}; "
        + ", ".join(f"{f}={'yes' if v else 'no'}" for f, v in flags.items())
        + f"; torch {torch.__version__}"
    )
    print(
        f"model={args.model} threads={args.threads} B={args.batch} input_dim={args.input_dim}"
        + (f" T={args.seq} H={args.hidden} layers={args.layers}" if args.model == "bc_rnn" else "")
    )
    shapes, net, x = model_products(args)
    flops = sum(2.0 * m * k * n * count for _, m, k, n, count in shapes)
    gflop = flops / 1e9
    peaks = _peaks(args, flags)
    print(f"model FLOPs per gradient step (the products, forward + backward): {gflop:.3f} GFLOP")
    fastest = _products_and_network(args, shapes, net, x, flops, peaks)
    for name in PRECISIONS:  # the peak is the fastest rate seen: a bound below a measurement is no bound
        if fastest[name] > peaks[name]:
            print(
                f"warning: a product or the network ran at {fastest[name]:.1f} GFLOP/s, faster than the square "
                f"{name} products' {peaks[name]:.1f} (busy machine? more --peak-seconds); "
                "the bound below uses the faster rate"
            )
            peaks[name] = fastest[name]
    measured = _measured(args, peaks, gflop)
    _bounds(args, peaks, gflop, measured)


if __name__ == "__main__":
    main()
