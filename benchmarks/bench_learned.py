"""Timing of the learned callbacks: numpy CKM vs torch CKM, and F_loc's batched predict.

The CKM (3 → 128 → 128 → 2) runs inside every plan, once over all horizon steps and candidate
k; this compares :class:`fgraph_models.isac.learning.callbacks.NumpyCkm` (float32 numpy) with the
same weights in
torch (the baseline), measured in the same run, at batch sizes 8, 80 and 800. It also times
``LearnedLocalizer.predict`` for 30 simultaneous runs (one closed-loop step).

    PYTHONPATH=. python3 benchmarks/bench_learned.py --models runs/d/quick_ad
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from fgraph_models.isac.learning.callbacks import load_ckm, load_localizer
from fgraph_models.isac.learning.checkpoints import load_state
from fgraph_models.isac.learning.nets import LocalizationCkm
from fgraph_models.isac.learning.training import ckm_inputs


def best_of(fn, repeat: int = 7, number: int = 200) -> float:
    """Best mean seconds per call over ``repeat`` rounds of ``number`` calls."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        for _ in range(number):
            fn()
        times.append((time.perf_counter() - start) / number)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--models", required=True, help="models folder from `isac train`")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    ckm = load_ckm(args.models)
    net = LocalizationCkm()
    net.load_state_dict(load_state(f"{args.models}/ckm.pt")["model"])
    net.eval()
    rng = np.random.default_rng(0)
    print("| batch | numpy CKM (µs) | torch CKM (µs, baseline) | speed-up |")
    print("|---|---|---|---|")
    for n in (8, 80, 800):
        pos = np.column_stack([rng.uniform(-50, 50, n), rng.uniform(-5, 5, n)])
        k = rng.choice(ckm.k_values, n)

        def torch_ckm(pos=pos, k=k):
            with torch.no_grad():
                x = torch.from_numpy(ckm_inputs(pos, k, ckm.centre, ckm.scale))
                return torch.exp(net(x).double()).numpy()

        assert np.allclose(ckm(pos, k), torch_ckm(), rtol=1e-4)
        t_np = best_of(lambda pos=pos, k=k: ckm(pos, k))
        t_torch = best_of(torch_ckm)
        print(f"| {n} | {t_np * 1e6:.1f} | {t_torch * 1e6:.1f} | {t_torch / t_np:.2f}× |")
    loc = load_localizer(args.models)
    cfr = (rng.standard_normal((30, 16, 400)) + 1j * rng.standard_normal((30, 16, 400))) * 1e-5
    k = rng.choice(loc.k_values, 30)
    t_loc = best_of(lambda: loc.predict(cfr.astype(np.complex64), k), repeat=3, number=5)
    print(f"\nF_loc predict, 30 runs (one closed-loop step): {t_loc * 1e3:.1f} ms "
          f"({args.threads} torch thread(s))")


if __name__ == "__main__":
    main()
