"""How fast BC-RNN's LSTM could train on this CPU: its FLOPs against the GEMM rate measured here.

    python benchmarks/lstm_roofline.py [--threads 2] [--input-dim 19] [--robomimic-steps-per-s X]

BC-RNN's trunk (the paper's low-dim preset: LSTM 2 x 400, T = 10, batch 100) is nearly all
matrix products: per layer, an input projection of all B*T rows and T recurrent products of B
rows, each (rows x K) @ (K x 4H). The backward pass runs two products of the same size per
forward one (the input gradient and the weight gradient). The script

1. counts those FLOPs per gradient step;
2. times torch's GEMM (oneDNN / MKL, whatever `torch.matmul` calls) at exactly those shapes, so
   the floor below is what this CPU's own GEMM can do, not a datasheet peak;
3. times `nn.LSTM` forward + backward at the same shape (the kernel demolearn and robomimic both
   call);
4. prints the floor (all products at the measured GEMM rate, nothing else) and, given robomimic's
   measured BC-RNN steps/s, the largest ratio any implementation of the same model could reach
   if the rest of the step (encoder, MLP, GMM head, Adam, sampling) cost nothing.

Last line: `roofline: lstm_ms=A floor_ms=B max_steps_per_s=C max_ratio=D`.
"""

from __future__ import annotations

import argparse
import time

import torch
from torch import nn


def _time(fn, repeats: int) -> float:
    for _ in range(3):
        fn()
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats


def gemm_seconds(rows: int, k: int, n: int, repeats: int) -> float:
    a, b = torch.randn(rows, k), torch.randn(k, n)
    return _time(lambda: a @ b, repeats)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=100)
    ap.add_argument("--seq", type=int, default=10)
    ap.add_argument("--hidden", type=int, default=400)
    ap.add_argument("--layers", type=int, default=2)
    ap.add_argument("--input-dim", type=int, default=19, help="Lift low-dim: eef pos 3 + quat 4 + gripper 2 + object 10")
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--robomimic-steps-per-s", type=float, default=None,
                    help="robomimic's BC-RNN steps/s measured in this session (compare_robomimic.py)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    b, t, h, g = args.batch, args.seq, args.hidden, 4 * args.hidden

    flops, floor = 0.0, 0.0
    print(f"threads={args.threads} B={b} T={t} H={h} layers={args.layers} input_dim={args.input_dim}")
    for layer in range(args.layers):
        k_in = args.input_dim if layer == 0 else h
        # forward: input projection of all B*T rows, then T recurrent products of B rows
        shapes = [("input proj", b * t, k_in, g, 1), ("recurrent", b, h, g, t)]
        for name, rows, k, n, count in shapes:
            s = gemm_seconds(rows, k, n, args.repeats)
            f = 2.0 * rows * k * n * count * 3  # forward + input grad + weight grad
            flops += f
            floor += 3 * s * count
            print(f"  layer {layer} {name:10s} ({rows} x {k}) @ ({k} x {n}) x{count}: "
                  f"{s * 1e3:.3f} ms each, {2 * rows * k * n / s / 1e9:.0f} GFLOP/s")

    lstm = nn.LSTM(args.input_dim, h, args.layers, batch_first=True)
    x = torch.randn(b, t, args.input_dim)

    def step() -> None:
        out, _ = lstm(x)
        out.pow(2).mean().backward()

    lstm_s = _time(step, args.repeats)
    print(f"FLOPs per gradient step (LSTM products, forward + backward): {flops / 1e9:.2f} GFLOP")
    print(f"floor at the measured GEMM rates: {floor * 1e3:.1f} ms; nn.LSTM forward + backward: "
          f"{lstm_s * 1e3:.1f} ms ({flops / lstm_s / 1e9:.0f} GFLOP/s, {floor / lstm_s:.0%} of the floor's rate)")
    max_rate = 1.0 / floor
    line = f"roofline: lstm_ms={lstm_s * 1e3:.1f} floor_ms={floor * 1e3:.1f} max_steps_per_s={max_rate:.2f}"
    if args.robomimic_steps_per_s:
        line += f" max_ratio={max_rate / args.robomimic_steps_per_s:.2f}"
    print(line)


if __name__ == "__main__":
    main()
