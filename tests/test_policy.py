"""The reference policies' training loss (``policy.decision_loss``)."""

import torch

from myrmb_data.policy import (
    ACTION_DIM,
    Policy,
    PolicyConfig,
    decision_loss,
    neg_log_likelihood,
    tanh_gaussian_log_prob,
)


def _batch(n: int = 4) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return {
        "images/wrist45": torch.randint(0, 256, (n, 32, 32, 3), generator=g, dtype=torch.uint8),
        "images/wrist225": torch.randint(0, 256, (n, 32, 32, 3), generator=g, dtype=torch.uint8),
        "z": torch.rand(n, generator=g),
        "action": torch.rand(n, ACTION_DIM, generator=g) * 1.6 - 0.8,
    }


def test_action_loss_is_squared_error_of_the_mean_plus_the_std_nll_around_it():
    cfg = PolicyConfig.for_task("low")
    out = torch.randn(4, 2 * ACTION_DIM)
    batch = _batch()
    a = batch["action"]
    expected = (torch.tanh(out[:, :ACTION_DIM]) - a).pow(2).sum(1) - tanh_gaussian_log_prob(out, a)
    assert torch.allclose(decision_loss(cfg, out, batch), expected)


def test_the_features_learn_from_the_mean_error_only():
    # Changing the log-std rows of the head changes the loss but not the gradient that reaches the
    # encoder: the std is a readout, as the loss's docstring says.
    torch.manual_seed(0)
    policy = Policy(PolicyConfig.for_task("low"))
    batch = _batch()

    def encoder_grad():
        policy.zero_grad()
        out, _ = policy(batch)
        decision_loss(policy.cfg, out, batch).mean().backward()
        return policy.z_fc.weight.grad.clone(), float(policy.head.weight.grad[ACTION_DIM:].abs().sum())

    before, std_grad = encoder_grad()
    with torch.no_grad():
        policy.head.weight[ACTION_DIM:] += 0.5
        policy.head.bias[ACTION_DIM:] -= 1.0
    after, _ = encoder_grad()
    assert std_grad > 0  # the std is still trained
    assert torch.allclose(before, after, atol=1e-7)


def test_skills_keep_cross_entropy():
    cfg = PolicyConfig.for_task("high")
    logits = torch.randn(5, 4)
    batch = {"skill": torch.tensor([0, 1, 2, 3, 0])}
    assert torch.equal(decision_loss(cfg, logits, batch), neg_log_likelihood(cfg, logits, batch))
