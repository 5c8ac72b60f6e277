"""Golden values of the binary Lovász hinge loss (Berman et al. 2018), for tests/lovasz_hinge.rs.

`lovasz_grad`, `lovasz_hinge_flat` and `lovasz_hinge(per_image=True)` are restated from the
reference `pytorch/lovasz_losses.py` of bermanmaxim/LovaszSoftmax (no `ignore` label); the
gradient is PyTorch autograd's through that code (the sort permutation is constant, as there).

Inputs: 3 images of 1×5×7 logits (normal, σ = 2, torch seed 0) with Bernoulli(0.4) labels;
image 2 has no foreground at all (the `gts = 0` case). Writes
tests/data/lovasz_hinge_golden.safetensors with `logits` and `labels` [3, 1, 5, 7], `loss` [1]
and `grad` [3, 1, 5, 7] (∂loss/∂logits).

Run: python scripts/golden_lovasz.py  (needs torch, safetensors).
"""
import torch
import torch.nn.functional as F
from safetensors.torch import save_file


def lovasz_grad(gt_sorted):
    p = len(gt_sorted)
    gts = gt_sorted.sum()
    intersection = gts - gt_sorted.float().cumsum(0)
    union = gts + (1 - gt_sorted).float().cumsum(0)
    jaccard = 1.0 - intersection / union
    if p > 1:
        jaccard[1:p] = jaccard[1:p] - jaccard[0:-1]
    return jaccard


def lovasz_hinge_flat(logits, labels):
    if len(labels) == 0:
        return logits.sum() * 0.0
    signs = 2.0 * labels.float() - 1.0
    errors = 1.0 - logits * signs
    errors_sorted, perm = torch.sort(errors, dim=0, descending=True)
    gt_sorted = labels[perm]
    grad = lovasz_grad(gt_sorted)
    return torch.dot(F.relu(errors_sorted), grad)


def lovasz_hinge(logits, labels):
    """per_image=True: the mean over images of the flat loss."""
    losses = [lovasz_hinge_flat(lg.reshape(-1), lb.reshape(-1)) for lg, lb in zip(logits, labels)]
    return torch.stack(losses).mean()


def main():
    torch.manual_seed(0)
    logits = (2.0 * torch.randn(3, 1, 5, 7, dtype=torch.float32)).requires_grad_(True)
    labels = (torch.rand(3, 1, 5, 7, dtype=torch.float32) < 0.4).float()
    labels[2] = 0.0
    loss = lovasz_hinge(logits, labels)
    loss.backward()
    save_file(
        {
            "logits": logits.detach().float().contiguous(),
            "labels": labels.float().contiguous(),
            "loss": loss.detach().float().reshape(1),
            "grad": logits.grad.float().contiguous(),
        },
        "tests/data/lovasz_hinge_golden.safetensors",
    )
    print("loss", loss.item())


if __name__ == "__main__":
    main()
