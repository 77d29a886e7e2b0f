"""Batched inference of a learned policy: actions per second of the numpy network
(:class:`controllers.mlp.MLP`, float32) on a batch of observations, against the same network in
float64 numpy and in torch (if installed) in the same run.

    python benchmarks/policy_speed.py [--policy PATH.npz] [--batch 4096] [--repeats 200]

Without ``--policy`` a 128 x 128 tanh network of the env's observation size (19) is drawn at
random (the shipped policies' shape). Target (issue 13): >= 1,000,000 actions/s at a batch of
4,096.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from controllers import mlp


def rate(f, x, repeats: int) -> float:
    """Median actions per second of ``f(x)`` over ``repeats`` calls (after a warm-up)."""
    f(x)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        f(x)
        times.append(time.perf_counter() - t)
    return x.shape[0] / float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--policy")
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--repeats", type=int, default=200)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    if args.policy:
        net = mlp.load(args.policy)
    else:
        sizes = [19, 128, 128, 3]
        shapes = list(zip(sizes[:-1], sizes[1:], strict=True))
        net = mlp.MLP([rng.normal(0, 1 / np.sqrt(a), (a, b)) for a, b in shapes],
                      [np.zeros(b) for _, b in shapes], ["tanh", "tanh", "identity"])  # fmt: skip
    x = rng.normal(size=(args.batch, net.n_inputs)).astype(np.float32)

    def float64(obs):  # the same network in float64, written out (its input clip, its output map)
        h = np.clip((np.asarray(obs, np.float64) - net.mean) / net.scale, -net.clip, net.clip)
        for w, b, a in zip(net.weights, net.biases, net.activations, strict=True):
            h = h @ w + b
            h = np.tanh(h) if a == "tanh" else (np.maximum(h, 0) if a == "relu" else h)
        return np.tanh(h) if net.output == "tanh" else np.clip(h, -1.0, 1.0)

    ours = rate(net, x, args.repeats)
    base = rate(float64, x, args.repeats)
    print(f"batch {args.batch}: MLP (float32) {ours:,.0f} actions/s; float64 numpy {base:,.0f} "
          f"({ours / base:.2f}x)", end="")  # fmt: skip
    try:
        import torch
    except ImportError:
        print()
        return
    torch.set_num_threads(1)
    layers = []
    for w, b, a in zip(net.weights, net.biases, net.activations, strict=True):
        lin = torch.nn.Linear(*w.shape)
        with torch.no_grad():
            lin.weight.copy_(torch.from_numpy(w.T.astype(np.float32)))
            lin.bias.copy_(torch.from_numpy(b.astype(np.float32)))
        layers += [lin] + ([torch.nn.Tanh()] if a == "tanh" else [])
        layers += [torch.nn.ReLU()] if a == "relu" else []
    out = torch.nn.Tanh() if net.output == "tanh" else torch.nn.Hardtanh(-1.0, 1.0)
    model = torch.nn.Sequential(*layers, out).eval()
    xt = torch.from_numpy(
        np.clip(
            (x - net.mean.astype(np.float32)) / net.scale.astype(np.float32), -net.clip, net.clip
        )
    )
    with torch.inference_mode():
        tr = rate(lambda v: model(v), xt, args.repeats)
    print(f"; torch (1 thread) {tr:,.0f} ({ours / tr:.2f}x)")
    diff = np.abs(net(x) - model(xt).detach().numpy()).max()
    diff64 = np.abs(net(x) - float64(x)).max()
    print(f"largest difference from torch: {diff:.1e}, from float64: {diff64:.1e}")


if __name__ == "__main__":
    main()
