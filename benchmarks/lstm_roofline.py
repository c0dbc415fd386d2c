"""How fast BC-RNN's LSTM (or BC's MLP) could train on this CPU: its FLOPs against the GEMM rate measured here.

    python benchmarks/lstm_roofline.py [--threads 2] [--input-dim 19] [--robomimic-steps-per-s X]
    python benchmarks/lstm_roofline.py --model bc [--robomimic-steps-per-s X]   # MLP 1024 x 1024, GMM 5

BC-RNN's trunk (the paper's low-dim preset: LSTM 2 x 400, T = 10, batch 100) is nearly all
matrix products. Per layer, in the cheapest arrangement there is: the input projection of all
B*T rows in one product; T recurrent products of B rows, forward and again backward (each step
needs the one before); the weight gradients summed over T in one product each; the input
gradient of all B*T rows in one product (none for the first layer, whose input needs none). The script

1. counts those FLOPs per gradient step;
2. times torch's GEMM (oneDNN / MKL, whatever `torch.matmul` calls) at exactly those shapes, so
   the floor below is what this CPU's own GEMM can do, not a datasheet peak;
3. times `nn.LSTM` forward + backward at the same shape (the kernel demolearn and robomimic both
   call);
4. prints the floor (all products at the measured GEMM rate, nothing else) and, given robomimic's
   measured BC-RNN steps/s, the largest ratio any implementation of the same model could reach
   if the rest of the step (encoder, MLP, GMM head, Adam, sampling) cost nothing.

`--model bc` does the same for BC's policy (input -> 1024 -> 1024 -> the GMM head's 75 outputs,
batch 100), timing the MLP's forward + backward in place of `nn.LSTM`.

Last line: `roofline: model=M net_ms=A floor_ms=B max_steps_per_s=C max_ratio=D`.
"""

from __future__ import annotations

import argparse
import itertools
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
    ap.add_argument("--model", choices=["bc_rnn", "bc"], default="bc_rnn")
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
    print(f"model={args.model} threads={args.threads} B={b} input_dim={args.input_dim}"
          + (f" T={t} H={h} layers={args.layers}" if args.model == "bc_rnn" else ""))
    # every matrix product of one gradient step, as (what, M, K, N, count): (M x K) @ (K x N), count times
    if args.model == "bc_rnn":
        shapes = []
        bt = b * t
        for layer in range(args.layers):
            k_in = args.input_dim if layer == 0 else h
            shapes += [
                (f"L{layer} fwd input proj", bt, k_in, g, 1),      # all T steps' inputs in one product
                (f"L{layer} fwd recurrent", b, h, g, t),          # sequential: h_t needs h_(t-1)
                (f"L{layer} bwd recurrent dh", b, g, h, t),       # sequential too
                (f"L{layer} bwd dW_hh", g, bt, h, 1),             # summed over T: one product
                (f"L{layer} bwd dW_ih", g, bt, k_in, 1),
            ]
            if layer > 0:  # the first layer's input needs no gradient
                shapes.append((f"L{layer} bwd d input", bt, g, k_in, 1))
        net: nn.Module = nn.LSTM(args.input_dim, h, args.layers, batch_first=True)
        x = torch.randn(b, t, args.input_dim)
    else:
        widths = [args.input_dim, 1024, 1024, 75]  # GMM head: 5 modes x (7 means + 7 stds) + 5 logits
        shapes = []
        for i, (k, n) in enumerate(itertools.pairwise(widths)):
            shapes += [(f"linear {i} fwd", b, k, n, 1), (f"linear {i} bwd dW", n, b, k, 1)]
            if i > 0:
                shapes.append((f"linear {i} bwd d input", b, n, k, 1))
        layers: list[nn.Module] = []
        for k, n in itertools.pairwise(widths):
            layers += [nn.Linear(k, n), nn.ReLU()]
        net = nn.Sequential(*layers[:-1])
        x = torch.randn(b, args.input_dim)
    for name, m, k, n, count in shapes:
        sec = gemm_seconds(m, k, n, args.repeats)
        flops += 2.0 * m * k * n * count
        floor += sec * count
        print(f"  {name:22s} ({m} x {k}) @ ({k} x {n}) x{count}: {sec * 1e3:.3f} ms each, "
              f"{2 * m * k * n / sec / 1e9:.0f} GFLOP/s")

    def step() -> None:
        out = net(x)
        out = out[0] if isinstance(out, tuple) else out
        out.pow(2).mean().backward()

    net_s = _time(step, args.repeats)
    print(f"FLOPs per gradient step (the products, forward + backward): {flops / 1e9:.2f} GFLOP")
    print(f"floor at the measured GEMM rates: {floor * 1e3:.1f} ms; the network's forward + backward: "
          f"{net_s * 1e3:.1f} ms ({flops / net_s / 1e9:.0f} GFLOP/s, {floor / net_s:.0%} of the floor's rate)")
    max_rate = 1.0 / floor
    line = (f"roofline: model={args.model} net_ms={net_s * 1e3:.1f} floor_ms={floor * 1e3:.1f} "
            f"max_steps_per_s={max_rate:.2f}")
    if args.robomimic_steps_per_s:
        line += f" max_ratio={max_rate / args.robomimic_steps_per_s:.2f}"
    print(line)


if __name__ == "__main__":
    main()
