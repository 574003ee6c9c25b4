"""Does a high-level reference policy see a tangle? A linear probe of its per-view image features.

    python benchmarks/judge_probe.py CKPT [--train 1500] [--val 400] [--seed 0]

Renders clean samples of the synthetic world's policy and policy-val streams (the judge's own training
and held-out data), takes each view's ResNet feature (before the views are averaged) and fits an
L2-regularised logistic regression for "Perturb rather than Route" (the two skills chosen in the same
place, told apart only by the loop) on the training samples; prints its held-out accuracy per view and
for the averaged features, beside the majority rate and the judge's own Perturb recall. A probe well
above the majority rate with a recall near 0 means the features see the loop but the head does not use
it: an optimisation problem, not an invisible cue.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from torch.nn import functional as F

from myrmb_data.judges.policy import images_to_input
from myrmb_data.judges.reference import load_checkpoint, to_torch
from myrmb_data.sources.synthetic.world import SyntheticSource
from myrmb_data.tasks import SKILLS

ROUTE, PERTURB = SKILLS.index("route"), SKILLS.index("perturb")


@torch.no_grad()
def view_features(policy, arrays: dict[str, np.ndarray], batch: int = 100) -> dict[str, np.ndarray]:
    out: dict[str, list[np.ndarray]] = {v: [] for v in policy.cfg.views}
    for a in range(0, len(arrays["z"]), batch):
        b = to_torch(arrays, slice(a, a + batch))
        for v in policy.cfg.views:
            out[v].append(policy.encoder.nets[v](images_to_input(b[f"images/{v}"])).numpy())
    return {v: np.concatenate(x) for v, x in out.items()}


def probe(x: np.ndarray, y: np.ndarray, xv: np.ndarray, yv: np.ndarray, l2: float = 1e-3) -> float:
    """Held-out accuracy of a logistic regression on standardised features (LBFGS)."""
    mu, sd = x.mean(0), x.std(0) + 1e-6
    xt, yt = torch.tensor((x - mu) / sd), torch.tensor(y, dtype=torch.float32)
    w = torch.zeros(x.shape[1], requires_grad=True)
    b = torch.zeros(1, requires_grad=True)
    opt = torch.optim.LBFGS([w, b], max_iter=300)

    def closure():
        opt.zero_grad()
        loss = F.binary_cross_entropy_with_logits(xt @ w + b, yt) + l2 * w.pow(2).sum()
        loss.backward()
        return loss

    opt.step(closure)
    with torch.no_grad():
        pred = (torch.tensor((xv - mu) / sd) @ w + b > 0).numpy()
    return float((pred == yv).mean())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("checkpoint")
    ap.add_argument("--train", type=int, default=1500)
    ap.add_argument("--val", type=int, default=400)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    policy, info, _ = load_checkpoint(args.checkpoint, "high")
    src = SyntheticSource()
    data = {
        s: src.references("high", range(n), args.seed, stream=s, workers=2).arrays
        for s, n in (("policy", args.train), ("policy-val", args.val))
    }
    feats = {s: view_features(policy, d) for s, d in data.items()}
    keep = {s: np.isin(d["skill"], [ROUTE, PERTURB]) for s, d in data.items()}
    y = {s: data[s]["skill"][keep[s]] == PERTURB for s in data}
    with torch.no_grad():
        logits = torch.cat(
            [policy(to_torch(data["policy-val"], slice(a, a + 100)))[0] for a in range(0, args.val, 100)]
        )
    decided = logits.argmax(1).numpy()[data["policy-val"]["skill"] == PERTURB]
    print(f"{args.checkpoint}: {info['metrics']}")
    majority = 1 - y["policy-val"].mean()
    print(f"judge's Perturb recall {np.mean(decided == PERTURB):.3f}; majority rate {majority:.3f}")
    views = {v: {s: feats[s][v][keep[s]] for s in data} for v in policy.cfg.views}
    views["mean of views"] = {s: np.mean([feats[s][v] for v in policy.cfg.views], 0)[keep[s]] for s in data}
    for name, x in views.items():
        acc = probe(x["policy"], y["policy"], x["policy-val"], y["policy-val"])
        print(f"{name:<14} Perturb-vs-Route probe accuracy {acc:.3f}")


if __name__ == "__main__":
    main()
